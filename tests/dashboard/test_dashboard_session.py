"""The dashboard's training session without a browser: live changes reach the next iteration, run control,
new runs keep the old curves, a failing backend pauses training while the server keeps serving, and the
hardware rig (the real serial code path over a pty) connects, fails to connect, faults and reconnects."""

from __future__ import annotations

import math
import os
import re
import threading
import time
import tty
import urllib.request
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from viser import _messages

from app.backends import Evaluation
from app.config import TrainConfig
from app.dashboard import Dashboard, PresenterGate, TrainingSession
from app.dashboard.choices import DASHBOARD_DEFAULTS, adjust_settings
from app.dashboard.fields import NUMBERS, bounded, config_changes
from app.dashboard_cmd import DashboardCommand
from app.errors import ConfigError
from app.presets import preset
from app.run_dir import RunDirectory
from app.tasks import make_task
from hardware import Emulator, EmulatorConfig
from tests.support import free_port, wait_for

pytestmark = pytest.mark.timeout(120)

# The pendulum on the DRS with two pairs: an iteration takes milliseconds once compiled.
FAST = DASHBOARD_DEFAULTS.replace(backend="drs", pairs=2, surrogate="gradient", alpha=0.5)
ROBOT_A = FAST.replace(env="mass-spring", robot="robotA")
WAIT_S = 60.0


@pytest.fixture(autouse=True)
def _no_stray_threads():
    """Every session and dashboard a test starts must stop: no training or replay thread outlives it."""
    yield
    names = {"training-session", "replay-rollouts", "scene-replay", "dashboard-refresher", "rig-emulator"}
    deadline = time.monotonic() + 10
    while any(t.name in names for t in threading.enumerate()) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [t.name for t in threading.enumerate() if t.name in names]


@pytest.fixture
def make_session(tmp_path):
    sessions: list[TrainingSession] = []

    def make(config=FAST, *, autostart: bool = False) -> TrainingSession:
        session = TrainingSession(config, tmp_path / f"runs{len(sessions)}", autostart=autostart)
        sessions.append(session)
        session.start_thread()
        session.wait_until(lambda snapshot: len(snapshot.runs) == 1, WAIT_S)
        return session

    yield make
    for session in sessions:
        session.stop()


def rows(session: TrainingSession, run: int = -1) -> list[dict]:
    return RunDirectory(session.snapshot().runs[run].path).read_log()


def step(session: TrainingSession, times: int = 1) -> list[dict]:
    """Run ``times`` iterations one Step at a time; the current run's log rows."""
    for _ in range(times):
        done = len(session.snapshot().runs[-1].costs)
        session.step()
        session.wait_until(lambda snapshot, done=done: len(snapshot.runs[-1].costs) == done + 1, WAIT_S)
    return rows(session)


def test_a_new_alpha_applies_at_the_next_iteration_and_appears_in_its_record(make_session):
    session = make_session()
    step(session)
    session.update(alpha=0.2)
    first, second = step(session)
    assert (first["alpha"], first["config_version"]) == (0.5, 0)
    assert (second["alpha"], second["config_version"]) == (0.2, 1)
    assert any(e.iteration == 1 and e.text == "α 0.5 → 0.2" for e in session.snapshot().events)
    with pytest.raises(ConfigError, match=r"--alpha = 1.5 is invalid: must be a number in \[0, 1\]"):
        session.update(alpha=1.5)
    assert session.config.alpha == 0.2


def surrogate_norm(session: TrainingSession, theta: np.ndarray, toi: bool) -> float:
    cost = make_task(session.latest_policy().config).drs_cost(toi)
    return float(jnp.linalg.norm(jax.jit(jax.grad(cost))(jnp.asarray(theta))))


def test_the_toi_switch_changes_the_surrogate_source(make_session):
    session = make_session(ROBOT_A)
    theta0 = session.latest_policy().theta
    (naive,) = step(session)
    theta1 = session.latest_policy().theta
    session.update(toi=True)
    _, toi = step(session)
    assert (naive["toi"], toi["toi"]) == (False, True)
    assert naive["surrogate_norm"] == pytest.approx(surrogate_norm(session, theta0, toi=False), rel=1e-4)
    assert toi["surrogate_norm"] == pytest.approx(surrogate_norm(session, theta1, toi=True), rel=1e-4)
    assert toi["surrogate_norm"] != pytest.approx(surrogate_norm(session, theta1, toi=False), rel=1e-3)


def test_the_backend_switch_takes_effect_at_the_next_iteration(make_session):
    session = make_session()
    step(session)
    session.update(backend="reality", gap=0.5)
    step(session)
    session.update(backend="drs")
    assert [row["backend"] for row in step(session)] == ["drs", "reality", "drs"]
    assert any("backend Simulated (DRS) → Reality model" in e.text for e in session.snapshot().events)


def test_pause_stops_iterations(make_session):
    session = make_session(autostart=True)
    session.wait_until(lambda snapshot: len(snapshot.runs[-1].costs) >= 3, WAIT_S)
    session.pause()
    paused = session.wait_idle(WAIT_S)
    time.sleep(1.0)  # long enough for tens of iterations, had any started
    assert len(session.snapshot().runs[-1].costs) == len(paused.runs[-1].costs) == len(rows(session))
    assert paused.status.state == "paused"


def test_step_runs_exactly_one_iteration(make_session):
    session = make_session()
    assert rows(session) == []
    for expected in (1, 2):
        session.step()
        session.wait_idle(WAIT_S)
        assert len(rows(session)) == expected


def test_reset_starts_a_new_run_from_theta0_and_keeps_the_previous_curve(make_session):
    session = make_session()
    theta0 = session.latest_policy().theta
    first_run = step(session, 3)
    session.reset()
    snapshot = session.wait_until(lambda snapshot: len(snapshot.runs) == 2, WAIT_S)
    assert len(snapshot.runs[0].costs) == 3
    np.testing.assert_array_equal(session.latest_policy().theta, theta0)
    (restarted,) = step(session)
    assert restarted["iteration"] == 0 and restarted["cost"] == first_run[0]["cost"]
    assert snapshot.runs[0].path != snapshot.runs[1].path


def test_an_environment_switch_starts_a_new_run_and_keeps_the_previous_curve(make_session):
    session = make_session()
    step(session, 2)
    session.update(env="mass-spring", robot="robotA")
    snapshot = session.wait_until(lambda snapshot: len(snapshot.runs) == 2, WAIT_S)
    (record,) = step(session)
    assert record["env"] == "mass-spring" and record["iteration"] == 0
    assert [curve.env_label for curve in snapshot.runs] == ["pendulum", "mass-spring robotA"]
    assert len(session.snapshot().runs[0].costs) == 2 and len(rows(session, 0)) == 2


def test_an_algorithm_switch_starts_a_new_run_with_sigma_in_the_new_convention(make_session):
    session = make_session()
    notices = session.update(algo="vanilla")
    session.wait_until(lambda snapshot: len(snapshot.runs) == 2, WAIT_S)
    assert session.config.sigma == pytest.approx(FAST.sigma / math.sqrt(4801))
    assert any("σ/√n" in notice for notice in notices)
    (record,) = step(session)
    assert record["algo"] == "vanilla" and record["sigma"] == pytest.approx(FAST.sigma / math.sqrt(4801))


class UnpluggedBackend:
    """The real backend, unplugged: every evaluation raises, as a serial rig that went away would."""

    def __init__(self, inner):
        self.inner, self.name = inner, "unplugged"

    def evaluate(self, thetas: np.ndarray) -> Evaluation:
        raise OSError("rig not responding on /dev/ttyUSB0")

    def close(self) -> None:
        self.inner.close()


def test_a_failing_backend_pauses_training_with_the_error_shown_while_the_server_keeps_serving(tmp_path):
    session = TrainingSession(FAST, tmp_path, autostart=False)
    dashboard = Dashboard(session, port=free_port())
    dashboard.start()
    try:
        session.wait_until(lambda snapshot: len(snapshot.runs) == 1, WAIT_S)
        step(session)
        session.wait_idle(WAIT_S)
        session.trainer.backend = UnpluggedBackend(session.trainer.backend)
        session.start()
        failed = session.wait_until(lambda snapshot: snapshot.status.state == "error", WAIT_S)
        assert not failed.running and "OSError: rig not responding on /dev/ttyUSB0" in failed.status.message
        assert any("error, training paused" in event.text for event in failed.events)
        assert len(rows(session)) == 1
        deadline = time.monotonic() + 10
        while "rig not responding" not in dashboard.status.content and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "Error" in dashboard.status.content and "rig not responding" in dashboard.status.content
        with urllib.request.urlopen(dashboard.url, timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read().lower()
        # The unplugged backend changed nothing: switching the backend and Start continue the run.
        session.update(backend="reality", gap=0.0)
        session.start()
        session.wait_until(lambda snapshot: len(snapshot.runs[-1].costs) >= 3, WAIT_S)
        assert [row["iteration"] for row in rows(session)[:3]] == [0, 1, 2]
        assert rows(session)[1]["backend"] == "reality"
        assert _messages.ShareUrlRequest not in dashboard.server._websock_server._incoming_handlers
    finally:
        dashboard.stop()


def test_the_race_runs_three_tuned_methods_side_by_side_from_the_same_theta0_to_one_budget(make_session):
    session = make_session(FAST.replace(episodes_budget=30))
    step(session)
    session.race()
    spreads = []

    def finished(snapshot) -> bool:
        if snapshot.race is not None and all(curve.episodes for curve in snapshot.race.curves):
            spreads.append(
                max(c.episodes[-1] for c in snapshot.race.curves)
                - min(c.episodes[-1] for c in snapshot.race.curves)
            )
        return snapshot.race is not None and snapshot.race.finished

    snapshot = session.wait_until(finished, WAIT_S * 2)
    race = snapshot.race
    assert [leg.label for leg in race.plan.legs] == ["Guided-ES", "Vanilla-ES", "CMA-ES"]
    assert [curve.label for curve in race.curves] == ["race: Guided-ES", "race: Vanilla-ES", "race: CMA-ES"]
    # Each at its tuned settings (app.presets: P = 6, 11, 4 on the pendulum), all on the session's backend
    # and seed.
    configs = [TrainConfig.from_json(RunDirectory(curve.path).read_config()) for curve in race.curves]
    tuned = [preset("pendulum", algo).pairs for algo in ("guided", "vanilla", "cma")]
    assert [c.pairs for c in configs] == tuned and {c.backend for c in configs} == {"drs"}
    assert configs[2].cma_diagonal and {c.seed for c in configs} == {FAST.seed}
    per_iteration = [2 * c.pairs + 1 for c in configs]
    for curve, size in zip(race.curves, per_iteration, strict=True):
        assert 30 - size < curve.episodes[-1] <= 30 + size
    # Side by side: the legs never drifted further apart than one iteration of the largest.
    assert spreads and max(spreads) <= max(per_iteration)
    # The centroid's first cost is θ0's on the deterministic DRS: the same for all three.
    assert len({curve.costs[0] for curve in race.curves}) == 1
    assert "cost ≤ 3" in race.card and "final cost (median of the last 15): Guided-ES" in race.card
    assert any(event.text.startswith("race finished") for event in snapshot.events)
    # The run from before the race is kept, paused, and continues on Start.
    assert len(snapshot.runs) == 1 and not snapshot.running and len(snapshot.runs[0].costs) == 1
    session.start()
    session.wait_until(lambda s: len(s.runs[0].costs) >= 2, WAIT_S)


def test_save_and_load_continue_a_run_in_a_copy(make_session):
    session = make_session()
    step(session, 2)
    saved = session.save_run("demo")
    session.wait_idle(WAIT_S)
    assert len(RunDirectory(saved).read_log()) == 2
    step(session)
    session.load_run("demo")
    snapshot = session.wait_until(lambda s: len(s.runs) == 2, WAIT_S)
    assert snapshot.runs[1].costs == snapshot.runs[0].costs[:2]
    (*_, resumed) = step(session)
    assert resumed["iteration"] == 2 and len(RunDirectory(saved).read_log()) == 2
    with pytest.raises(ConfigError, match=r"run name '\.\./evil' is invalid"):
        session.save_run("../evil")
    with pytest.raises(ConfigError, match="is not a run directory"):
        session.load_run("..")


def test_typed_values_are_clamped_with_a_notice_or_rejected_with_the_reason():
    assert bounded(NUMBERS["alpha"], 1.5) == (1.0, "α = 1.5 is outside [0, 1]: clamped to 1")
    assert bounded(NUMBERS["pairs"], 0) == (1, "P = 0 is outside [1, 1000]: clamped to 1")
    assert bounded(NUMBERS["sigma"], 0.3) == (0.3, None)
    assert bounded(NUMBERS["episodes_budget"], 0) == (None, None)
    with pytest.raises(ConfigError, match="σ = nan is invalid"):
        bounded(NUMBERS["sigma"], math.nan)
    assert config_changes("environment", "mass-spring robotC") == {"env": "mass-spring", "robot": "robotC"}
    with pytest.raises(ConfigError, match="algorithm 'Hill climbing' is invalid: must be one of Guided-ES"):
        config_changes("algo", "Hill climbing")


def test_cma_es_on_the_pendulum_keeps_a_diagonal_covariance():
    config, notices = adjust_settings(FAST, FAST.replace(algo="cma"))
    assert config.cma_diagonal and config.lr == 1.0 and len(notices) == 3
    assert adjust_settings(config, config.replace(cma_diagonal=False))[0].cma_diagonal


def test_the_presenter_gate_admits_only_the_token():
    assert PresenterGate().may_change(7)
    gate = PresenterGate("abcd2345", retry_delay_s=0.2)
    assert not gate.may_change(7) and not gate.may_change(None)
    assert gate.unlock(7, "wrong") == "wrong presenter token"
    assert gate.unlock(7, "abcd2345") == "too fast: wait 1 s before trying again"
    time.sleep(0.25)
    assert gate.unlock(7, " ABCD2345 ") is None and gate.may_change(7) and not gate.may_change(8)
    gate.forget(7)
    assert not gate.may_change(7)
    token = PresenterGate.with_new_token().token
    assert len(token) == 8 and token != PresenterGate.with_new_token().token


def test_run_directories_land_under_the_runs_dir(make_session, tmp_path):
    session = make_session()
    step(session)
    assert Path(session.snapshot().runs[0].path).parent == tmp_path / "runs0"


def test_the_command_binds_loopback_unless_shared_on_the_lan():
    assert DashboardCommand().bind_host == "127.0.0.1"
    assert DashboardCommand(share_lan=True).bind_host == "0.0.0.0"
    assert DashboardCommand(host="192.168.1.5", share_lan=True).bind_host == "192.168.1.5"
    with pytest.raises(
        ConfigError, match=r"--host = '0\.0\.0\.0' would serve the network without a presenter token"
    ):
        DashboardCommand(host="0.0.0.0")
    with pytest.raises(ConfigError, match=r"--port = 0 is invalid: must be an integer in \[1, 65535\]"):
        DashboardCommand(port=0)


def test_the_replay_speed_at_start_is_checked_against_the_sliders_range():
    assert DashboardCommand(replay_speed=0).replay_speed == 0 and DashboardCommand().replay_speed == 1.0
    for bad in (-0.5, 4.5, float("nan"), True, "fast"):
        with pytest.raises(
            ConfigError, match=r"--replay-speed = .* is invalid: must be a number in \[0, 4\]"
        ):
            DashboardCommand(replay_speed=bad)


EMULATOR_LINE = r"rig: connected to /dev/pts/\d+ \(emulator, firmware 'ges-drs emulator', max current 3 A\)"


def rig_settled(snapshot) -> bool:
    return not snapshot.rig.startswith("rig: connecting")


def test_choosing_the_rig_without_a_port_connects_the_built_in_emulator_for_the_next_iteration(make_session):
    session = make_session()
    step(session)
    assert session.snapshot().rig == "rig: not connected"
    session.update(backend="hardware")
    connected = session.wait_until(rig_settled, WAIT_S)
    assert re.fullmatch(EMULATOR_LINE, connected.rig), connected.rig
    assert (session.config.backend, session.config.port) == ("hardware", None)
    assert [row["backend"] for row in step(session, 2)] == ["drs", "hardware", "hardware"]
    assert any(event.text == "backend Simulated (DRS) → Hardware rig" for event in session.snapshot().events)
    session.update(backend="drs")
    step(session)
    assert session.snapshot().rig == "rig: not connected"  # the emulator stopped (the fixture checks)


def silent_port() -> tuple[str, list[int]]:
    """A pty nobody serves: the rig's HELLO goes unanswered."""
    controller, device = os.openpty()
    tty.setraw(device)
    return os.ttyname(device), [controller, device]


def test_a_rig_that_cannot_connect_is_reported_and_the_session_stays_on_its_backend(make_session):
    silent, descriptors = silent_port()
    session = make_session(autostart=True)
    try:
        with Emulator(EmulatorConfig(lockstep=True, protocol_version=2)) as old_firmware:
            failures = {
                "/dev/does-not-exist": "cannot open rig port '/dev/does-not-exist'",
                silent: f"no answer to HELLO from {silent} within 1 s",
                old_firmware.path: f"{old_firmware.path} ('ges-drs emulator') speaks rig protocol version 2",
            }
            for port, reason in failures.items():
                done = len(session.wait_until(lambda s: len(s.runs[-1].costs) >= 1, WAIT_S).runs[-1].costs)
                session.connect_rig(port)
                if port == silent:
                    # The handshake waits up to 1 s on the training thread, never on the session's lock.
                    time.sleep(0.4)
                    started = time.monotonic()
                    assert session.snapshot().rig == f"rig: connecting to {silent}…"
                    assert time.monotonic() - started < 0.1
                failed = session.wait_until(rig_settled, WAIT_S)
                assert failed.rig.startswith("rig: error: ") and reason in failed.rig, failed.rig
                assert any(
                    reason in event.text and event.text.endswith("still evaluating on Simulated (DRS)")
                    for event in failed.events
                )
                assert failed.running and failed.status.state == "training"
                assert (session.config.backend, session.config.port) == ("drs", None)
                session.wait_until(lambda s, done=done: len(s.runs[-1].costs) >= done + 2, WAIT_S)
            assert old_firmware.firmware.commands == 0
        # Paused, a failed attempt leaves it paused.
        session.pause()
        paused = len(session.wait_idle(WAIT_S).runs[-1].costs)
        session.connect_rig("/dev/does-not-exist")
        failed = session.wait_until(rig_settled, WAIT_S)
        assert not failed.running and failed.status.state == "paused" and len(failed.runs[-1].costs) == paused
        assert {row["backend"] for row in rows(session)} == {"drs"}
    finally:
        for descriptor in descriptors:
            os.close(descriptor)


def test_a_rig_fault_pauses_training_with_its_message_and_a_reconnect_resumes(make_session, tmp_path):
    link = str(tmp_path / "rig")
    # About 2,500 replies an iteration (5 episodes of 500 steps and a reset): the disconnect hits the second.
    faults = ("disconnect:after=3000,seconds=0.2",)
    with Emulator(EmulatorConfig(lockstep=True, link=link, faults=faults)) as emulator:
        session = make_session()
        for _ in range(2):  # connecting again to the same port releases it first: no e-stop from the old
            session.connect_rig(link)
            connected = session.wait_until(rig_settled, WAIT_S)
            assert connected.rig.startswith(f"rig: connected to {link} (firmware 'ges-drs emulator'")
        session.start()
        failed = session.wait_until(lambda s: s.status.state == "error", WAIT_S)
        assert not failed.running
        assert f"RigConnectionError: lost the connection to {link}" in failed.status.message
        assert failed.rig.startswith(f"rig: error: lost the connection to {link}")
        assert any("error, training paused: RigConnectionError" in event.text for event in failed.events)
        (first,) = rows(session)  # the iteration the disconnect broke recorded nothing
        assert first["backend"] == "hardware" and math.isfinite(first["cost"]) and first["dropped_pairs"] == 0
        assert wait_for(emulator.connected.is_set, timeout=5.0)
        session.connect_rig(link)
        assert session.wait_until(rig_settled, WAIT_S).rig.startswith(f"rig: connected to {link}")
        session.start()
        session.wait_until(lambda s: len(s.runs[-1].costs) >= 3, WAIT_S)
        session.pause()
        session.wait_idle(WAIT_S)
        logged = rows(session)
        assert [row["iteration"] for row in logged[:3]] == [0, 1, 2]
        assert {row["backend"] for row in logged} == {"hardware"}
        assert all(math.isfinite(row["cost"]) for row in logged)


def test_the_rig_is_refused_on_a_mass_spring_robot(make_session):
    session = make_session(ROBOT_A)
    with pytest.raises(ConfigError, match="--backend = 'hardware' is invalid for --env mass-spring"):
        session.connect_rig(None)
    assert session.config.evaluation_backend == "drs" and session.snapshot().rig == "rig: not connected"


def test_a_failed_connect_during_an_algorithm_switch_keeps_the_run_training(make_session, tmp_path):
    session = make_session(autostart=True)
    session.wait_until(lambda snapshot: len(snapshot.runs[-1].costs) >= 2, WAIT_S)
    session.update(algo="vanilla")  # a new run, queued...
    session.connect_rig("/dev/ttyNOPE")  # ...on a rig that is not there
    kept = session.wait_until(
        lambda snapshot: any("the new run could not start" in event.text for event in snapshot.events), WAIT_S
    )
    assert "No such file or directory" in kept.rig and kept.running and kept.config.algo == "guided"
    done = len(kept.runs[-1].costs)
    session.wait_until(lambda snapshot: len(snapshot.runs[-1].costs) >= done + 2, WAIT_S)
    assert len(session.snapshot().runs) == 1 and session.snapshot().status.state == "training"
    assert [path.name for path in (tmp_path / "runs0").iterdir()] == [session.snapshot().runs[0].path.name]
    session.reset()  # and a reset on the kept settings starts a real run
    session.wait_until(lambda snapshot: len(snapshot.runs) == 2 and snapshot.runs[-1].costs, WAIT_S)
    assert all((path / "checkpoint.npz").exists() for path in (tmp_path / "runs0").iterdir())


def test_sigma_stays_in_range_and_returns_unchanged_across_algorithm_switches(make_session):
    session = make_session(FAST.replace(sigma=0.5))
    sigmas = []
    for algo in ("vanilla", "gd", "guided", "vanilla", "gd", "guided"):
        session.update(algo=algo)
        sigmas.append(session.config.sigma)
    assert sigmas[2] == sigmas[5] == 0.5 and sigmas[0] == pytest.approx(0.5 / math.sqrt(4801))
    session.update(algo="vanilla")
    session.update(sigma=1.0)  # per coordinate: a perturbation of norm √4801 ≈ 69
    assert session.update(algo="guided") == [
        "σ → 10, the norm of the same perturbation, clamped to [1e-06, 10]"
    ]
    limit = NUMBERS["sigma"]
    assert limit.low <= session.config.sigma == 10.0 <= limit.high
    session.update(algo="vanilla")
    assert session.config.sigma == 1.0  # the norm was kept unclamped, so nothing drifted
