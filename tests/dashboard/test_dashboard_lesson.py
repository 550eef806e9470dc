"""Lesson mode: every control of a built panel has a help text; the task sentences; controls that do not
apply are hidden and labels say what is in use; an environment switch applies its tuned settings; and the
class sequence of docs/lesson.md applies its steps to a real training session."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import pytest

from app.dashboard import Dashboard, PresenterGate, TrainingSession
from app.dashboard.choices import DASHBOARD_DEFAULTS, tuned_changes
from app.dashboard.lesson import LESSON, LessonProgress, apply_step, task_sentence
from app.dashboard.relevance import control_labels, shown_controls
from app.experiments.protocol import PENDULUM
from app.presets import MASS_SPRING_GUIDED, MASS_SPRING_PRESETS, PENDULUM_GUIDED, PENDULUM_PRESETS
from tests.dashboard.browser_support import CHROMIUM, START_S, DashboardProcess, open_page
from tests.dashboard.dashboard_clients import raw_client

pytestmark = pytest.mark.timeout(240)

FAST = DASHBOARD_DEFAULTS.replace(backend="drs", pairs=2, surrogate="gradient")
WAIT_S = 90.0


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    session = TrainingSession(FAST, tmp_path_factory.mktemp("runs"), autostart=False)
    dashboard = Dashboard(session, port=0, gate=PresenterGate("abcd2345"))
    dashboard.start()
    session.wait_until(lambda snapshot: len(snapshot.runs) == 1, WAIT_S)
    yield dashboard
    dashboard.stop()


def connected_panel(dashboard: Dashboard):
    """Connect a client and return its control panel once built (the socket stays open meanwhile)."""
    client = raw_client(dashboard.port)
    deadline = time.monotonic() + 30
    while not dashboard.panels and time.monotonic() < deadline:
        time.sleep(0.05)
    assert dashboard.panels, "the client's panel was never built"
    return client, next(iter(dashboard.panels.values()))


def test_every_control_of_a_built_panel_has_a_help_text_with_something_to_try(served):
    client, panel = connected_panel(served)
    with client:
        handles = list(panel.client.gui._gui_input_handle_from_uuid.values())
        assert len(handles) >= 35  # buttons, numbers, dropdowns, checkboxes, texts of every folder
        missing = [handle.label for handle in handles if not handle.hint]
        assert not missing, f"controls without a help text: {missing}"
        without_try = [handle.label for handle in handles if "Try this" not in handle.hint]
        assert not without_try, f"help texts without a 'Try this': {without_try}"
        assert "Σ = (α/n)·I + ((1−α)/k)·UUᵀ" in panel.inputs["alpha"].hint
        assert "2P + 1 episodes" in panel.inputs["pairs"].hint


def test_the_task_sentence_states_the_task_and_what_the_cost_means():
    pendulum = task_sentence(DASHBOARD_DEFAULTS)
    assert "a third as strong as gravity" in pendulum and "Σₜ (Eₜ − E_target)²" in pendulum
    robot = task_sentence(MASS_SPRING_GUIDED)
    assert "robotB" in robot and "−x of its head" in robot and "negative is good" in robot


def test_controls_that_do_not_apply_are_hidden_and_labels_say_what_is_in_use():
    pendulum = shown_controls(DASHBOARD_DEFAULTS)
    assert not pendulum["toi"] and pendulum["gap"] and pendulum["alpha"] and pendulum["port"]
    vanilla = shown_controls(PENDULUM.methods["vanilla"])
    assert not any(vanilla[name] for name in ("alpha", "beta", "k", "surrogate", "sim_steps"))
    assert vanilla["sigma"] and vanilla["pairs"] and vanilla["optimizer"]
    robot = shown_controls(MASS_SPRING_GUIDED)
    assert robot["toi"] and not robot["gap"] and not robot["port"] and not robot["Connect"]
    assert not shown_controls(MASS_SPRING_GUIDED.replace(surrogate="gradient"))["sim_steps"]
    assert shown_controls(PENDULUM.methods["cma"])["cma_diagonal"] and not pendulum["cma_diagonal"]
    assert control_labels(MASS_SPRING_GUIDED)["surrogate"] == "surrogate (naive contact)"
    assert control_labels(MASS_SPRING_GUIDED.replace(toi=True))["surrogate"] == "surrogate (TOI contact)"
    on_rig = DASHBOARD_DEFAULTS.replace(backend="hardware", port="/dev/ttyACM0")
    assert control_labels(on_rig)["backend"] == "evaluation (rig: /dev/ttyACM0)"
    assert not shown_controls(on_rig)["gap"]  # a real rig has no gap to set


def test_the_built_panel_hides_what_does_not_apply_after_a_switch(served):
    client, panel = connected_panel(served)
    with client:
        assert not panel.controls["toi"].visible and panel.controls["alpha"].visible
        served.session.update(**tuned_changes("mass-spring", "robotB", "vanilla"))
        served.session.wait_until(lambda snapshot: snapshot.config.env == "mass-spring", WAIT_S)
        deadline = time.monotonic() + 10
        while panel.controls["alpha"].visible and time.monotonic() < deadline:
            time.sleep(0.05)  # the refresher syncs every panel within half a second
        assert not panel.controls["alpha"].visible and not panel.controls["toi"].visible
        assert "robotB" in panel.task.content


def test_an_environment_switch_applies_that_environments_tuned_settings():
    robot_c = DASHBOARD_DEFAULTS.replace(**tuned_changes("mass-spring", "robotC", "guided"))
    assert robot_c == MASS_SPRING_GUIDED.replace(robot="robotC", iterations=robot_c.iterations)
    back = robot_c.replace(**tuned_changes("pendulum", None, "guided"))
    assert back == DASHBOARD_DEFAULTS.replace(robot="robotC")
    vanilla = DASHBOARD_DEFAULTS.replace(algo="vanilla").replace(**tuned_changes("pendulum", None, "vanilla"))
    tuned = PENDULUM_PRESETS["vanilla"]
    assert (vanilla.sigma, vanilla.pairs, vanilla.lr, vanilla.optimizer) == (
        tuned.sigma,
        tuned.pairs,
        tuned.lr,
        tuned.optimizer,
    )
    seeded = DASHBOARD_DEFAULTS.replace(seed=7, episodes_budget=300)
    kept = seeded.replace(**tuned_changes("mass-spring", "robotA", "guided"))
    assert (kept.seed, kept.episodes_budget, kept.robot) == (7, 300, "robotA")


GD_TOI = MASS_SPRING_PRESETS["gd_toi"]


def test_the_lesson_sequence_applies_its_steps_to_a_session(tmp_path):
    session = TrainingSession(PENDULUM_GUIDED, tmp_path / "runs", autostart=False)
    session.start_thread()
    overlay = threading.Event()
    try:
        session.wait_until(lambda snapshot: len(snapshot.runs) == 1, WAIT_S)
        progress = LessonProgress()
        assert "press **Next in the lesson**" in progress.markdown()
        expectations = [
            lambda c: c.env == "pendulum" and c.alpha == 1.0,
            lambda c: c.alpha == PENDULUM_GUIDED.alpha,
            lambda c: (c.robot, c.algo, c.toi, c.evaluation_backend) == ("robotB", "gd", False, "drs"),
            lambda c: (
                (c.robot, c.algo, c.toi, c.lr, c.optimizer)
                == (
                    "robotB",
                    "gd",
                    True,
                    MASS_SPRING_PRESETS["gd_toi"].lr,
                    MASS_SPRING_PRESETS["gd_toi"].optimizer,
                )
            ),
            lambda c: c.env == "pendulum" and c.gap == 2.0 and c.evaluation_backend == "reality",
            lambda c: c.env == "pendulum" and c.alpha == PENDULUM_GUIDED.alpha,
        ]
        for number, expected in enumerate(expectations, start=1):
            step = progress.next_step()
            runs_before = len(session.snapshot().runs)
            apply_step(step, session, lambda shown: overlay.set() if shown else overlay.clear())
            snapshot = session.wait_until(
                lambda s, n=runs_before: len(s.runs) > n or s.race is not None, WAIT_S
            )
            assert expected(snapshot.config), (number, step.title, snapshot.config)
            assert overlay.is_set() == step.overlay
            if step.race:
                assert snapshot.race is not None and {leg.algo for leg in snapshot.race.plan.legs} == {
                    "guided",
                    "vanilla",
                    "cma",
                }
            else:
                # A new run from θ0: one more curve, and exactly one.
                time.sleep(0.5)
                assert len(session.snapshot().runs) == runs_before + 1, step.title
            assert progress.markdown().startswith(f"**Step {number} of {len(LESSON)}")
        assert progress.next_step() is None and "The lesson is over" in progress.markdown()
    finally:
        session.stop()


def test_a_lesson_step_leaves_the_run_before_it_untouched(tmp_path):
    """The TOI step starts its own run; the naive run it follows, still training when Next is pressed,
    gets no live change (no marker, one configuration version), so its curve stays the naive one."""
    naive_step, toi_step = LESSON[2], LESSON[3]
    session = TrainingSession(PENDULUM_GUIDED, tmp_path / "runs", autostart=True)
    session.start_thread()
    try:
        apply_step(naive_step, session, lambda shown: None)
        session.wait_until(lambda s: len(s.runs) == 2 and len(s.runs[-1].costs) >= 5, WAIT_S)
        apply_step(toi_step, session, lambda shown: None)
        snapshot = session.wait_until(lambda s: len(s.runs) == 3 and len(s.runs[-1].costs) >= 5, WAIT_S)
        naive, toi = snapshot.runs[1], snapshot.runs[2]
        assert naive.markers == [] and toi.markers == []
        rows = [json.loads(line) for line in (naive.path / "log.jsonl").read_text().splitlines()]
        assert {row["toi"] for row in rows} == {False} and {row["config_version"] for row in rows} == {0}
        assert snapshot.config.toi and snapshot.config.lr == MASS_SPRING_PRESETS["gd_toi"].lr
    finally:
        session.stop()


# Set GES_DRS_LESSON_SHOTS to a directory to save a screenshot of every step there (docs/lesson/ was made
# so, with GES_DRS_LESSON_ROWS=40 for curves worth looking at); the test itself waits for a few rows.
SHOTS = os.environ.get("GES_DRS_LESSON_SHOTS")
STEP_ROWS = int(os.environ.get("GES_DRS_LESSON_ROWS", "2"))
STEP_CHECKS = [
    lambda row, config: (row["env"], row["algo"], row["alpha"]) == ("pendulum", "guided", 1.0),
    lambda row, config: (row["env"], row["alpha"]) == ("pendulum", PENDULUM_GUIDED.alpha),
    lambda row, config: (
        (config["robot"], row["algo"], row["toi"], row["backend"]) == ("robotB", "gd", False, "drs")
    ),
    lambda row, config: (config["robot"], row["algo"], row["toi"]) == ("robotB", "gd", True),
    lambda row, config: (row["env"], config["gap"], row["backend"]) == ("pendulum", 2.0, "reality"),
]


def new_runs(runs_dir: Path, known: set[Path], count: int, rows: int) -> list[Path]:
    """The ``count`` run directories made since ``known``, once each has logged ``rows`` rows."""
    deadline = time.monotonic() + START_S * (4 if SHOTS else 1)  # a race to many rows takes minutes
    while time.monotonic() < deadline:
        made = sorted(set(runs_dir.glob("*/")) - known)
        logs = [path / "log.jsonl" for path in made]
        # Complete rows only: the trainer may be appending the next one.
        if len(made) >= count and all(log.exists() and log.read_text().count("\n") >= rows for log in logs):
            return made
        time.sleep(0.2)
    raise AssertionError(f"{count} new runs with {rows} rows never appeared under {runs_dir}")


def last_row(run: Path) -> tuple[dict, dict]:
    """The run's last complete log row (the trainer may be appending the next one) and its config."""
    text = run.joinpath("log.jsonl").read_text()
    complete = text[: text.rfind("\n") + 1].splitlines()
    return json.loads(complete[-1]), json.loads(run.joinpath("config.json").read_text())


@pytest.mark.slow
@pytest.mark.timeout(1800 if SHOTS else 240)
@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed (.ci/run installs it)")
def test_the_lesson_followed_in_the_browser(browser, tmp_path):
    """docs/lesson.md end to end: each Next in the lesson makes the run (or the race) the lesson describes."""
    runs_dir = tmp_path / "runs"
    process = DashboardProcess(runs_dir)
    page = open_page(browser, process.url)
    try:
        known = set(new_runs(runs_dir, set(), 1, 1))
        for number, step in enumerate(LESSON, start=1):
            page.get_by_role("button", name="Next in the lesson").click()
            page.get_by_text(f"Step {number} of {len(LESSON)} · {step.title}").wait_for(timeout=30_000)
            made = new_runs(runs_dir, known, 3 if step.race else 1, STEP_ROWS)
            known |= set(made)
            if step.race:
                assert sorted(path.name.split("-")[-2] for path in made) == ["cma", "guided", "vanilla"]
            else:
                row, config = last_row(made[-1])
                assert STEP_CHECKS[number - 1](row, config), (step.title, row, config)
            if SHOTS:
                time.sleep(3)  # the replay of a trained centroid reaches the scene
                # Notifications (headless Chromium's "software WebGL" notice, the step's own) cover the scene.
                page.add_style_tag(content="[class*=mantine-Notification] {display: none !important}")
                page.screenshot(path=str(Path(SHOTS) / f"step{number}.png"))
            if number == 3:  # robotB: the TOI box is shown, and ticking it changes the surrogates' contact
                page.get_by_label("TOI contact fix").check()
                deadline = time.monotonic() + 60
                while not last_row(made[-1])[0]["toi"] and time.monotonic() < deadline:
                    time.sleep(0.2)
                assert last_row(made[-1])[0]["toi"] is True
        assert page.get_by_text("The lesson is over").count() >= 1
    finally:
        page.close()
        process.stop()
