"""The experiment runner: summaries from logs, the paper's claims, the --quick plan, the local executor's
retries and resumes, and end-to-end runs of ``ges-drs reproduce`` and ``ges-drs tune`` (real trainers,
real reality model, real worker processes killed for real; tiny budgets)."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.errors import ConfigError
from app.experiments.executors import Execution, RunFailure, RunRetry, run_all
from app.experiments.protocol import MASS_SPRING, PENDULUM, get_experiment
from app.experiments.reproduce import ReproduceCommand, plan
from app.experiments.runs import RunOutcome, execute_run, finished_outcome
from app.experiments.sweep import run_with_progress, stages
from app.experiments.tune import OPTIMIZERS, TuneCommand, sample_settings, score
from app.run_dir import RunDirectory
from sims.reality.pools import PoolSettings, ProcessPool, make_pool
from tests.support import (
    DIES_ALWAYS,
    DIES_ONCE,
    FIRST_ATTEMPT_LOG,
    RAISES,
    attempts_of,
    leave_interrupted,
    log_lines,
    rows_of,
    scripted_execute,
    tiny_pendulum_run,
)


def test_quick_plans_two_seeds_of_every_method_with_the_reduced_budget(tmp_path):
    for experiment in (PENDULUM, MASS_SPRING):
        specs, budget, out = plan(experiment, ReproduceCommand(quick=True, out=tmp_path))
        assert budget == experiment.quick_budget and out == tmp_path
        assert {(spec.method, spec.seed) for spec in specs} == {
            (method, seed) for method in experiment.methods for seed in (0, 1)
        }
        for spec in specs:
            assert spec.directory == tmp_path / "runs" / spec.method / f"seed{spec.seed}"
            if spec.method in experiment.sim_only:
                assert spec.config.backend == "drs" and spec.config.episodes_budget is None
                assert spec.config.iterations == experiment.budget_of(spec.method, budget)
                assert (
                    spec.deploy.config.evaluation_backend == "reality"
                    and spec.deploy.config.seed == spec.seed
                )
            else:
                assert spec.config.episodes_budget == experiment.budget_of(spec.method, budget)
                assert spec.deploy is None


def test_the_full_plans_use_10_pendulum_seeds_and_5_mass_spring_seeds():
    assert {spec.seed for spec in plan(PENDULUM, ReproduceCommand())[0]} == set(range(10))
    assert {spec.seed for spec in plan(MASS_SPRING, ReproduceCommand())[0]} == set(range(5))
    assert {spec.seed for spec in plan(PENDULUM, ReproduceCommand(seeds=3))[0]} == set(range(3))


def test_pretrained_runs_start_from_the_sim_only_run_of_their_seed_and_bring_it_along(tmp_path):
    specs, _, _ = plan(PENDULUM, ReproduceCommand(seeds=2, methods=("guided_pretrained",), out=tmp_path))
    by_run = {(spec.method, spec.seed): spec for spec in specs}
    assert set(by_run) == {(m, s) for m in ("guided_pretrained", "gd_sim") for s in (0, 1)}
    for seed in (0, 1):
        assert by_run["guided_pretrained", seed].starts_from == by_run["gd_sim", seed].directory
    assert [{spec.method for spec in stage} for stage in stages(specs)] == [{"gd_sim"}, {"guided_pretrained"}]


def test_gap_two_evaluates_and_deploys_at_gap_two(tmp_path):
    specs, _, _ = plan(PENDULUM, ReproduceCommand(seeds=1, gap=2.0, out=tmp_path))
    assert {spec.config.gap for spec in specs} == {2.0}
    assert {spec.deploy.config.gap for spec in specs if spec.deploy} == {2.0}
    with pytest.raises(ConfigError, match=r"--gap = 2\.0 is invalid for mass-spring"):
        plan(MASS_SPRING, ReproduceCommand(gap=2.0))


def test_gd_budget_scales_with_the_experiment_budget():
    assert MASS_SPRING.budget_of("gd_toi") == 2_000
    assert MASS_SPRING.budget_of("gd_toi", 3_000) == 200
    assert MASS_SPRING.budget_of("guided", 3_000) == 3_000
    assert PENDULUM.budget_of("gd_sim") == 5_000 and PENDULUM.budget_of("gd_sim", 50) == 500


def test_bad_input_names_the_value():
    with pytest.raises(ConfigError, match="--seeds = 0 is invalid"):
        ReproduceCommand(seeds=0)
    with pytest.raises(ConfigError, match="unknown experiment 'cartpole'"):
        get_experiment("cartpole")
    with pytest.raises(ConfigError, match="--methods ppo unknown for pendulum"):
        plan(PENDULUM, ReproduceCommand(methods=("ppo",)))


def test_search_space_samples_valid_settings():
    rng = np.random.default_rng(0)
    for method, template in {**PENDULUM.methods, **MASS_SPRING.methods}.items():
        for index in range(20):
            settings = sample_settings(template, rng, n_params=4801, optimizer=OPTIMIZERS[index % 3])
            config = template.replace(**settings)  # validates every value
            assert config.algo == template.algo, method
            if "pairs" in settings:
                assert 1 <= settings["pairs"] <= 11
            if "lr" in settings:
                assert 1e-4 <= settings["lr"] <= 1.0
            if template.algo != "cma":
                assert settings["optimizer"] == OPTIMIZERS[index % 3]


def test_shooting_configurations_tie_the_simulators_lr_to_lr_about_half_the_time():
    rng = np.random.default_rng(1)
    drawn = [sample_settings(PENDULUM.methods["guided"], rng, 4801) for _ in range(200)]
    shooting = [settings for settings in drawn if settings.get("sim_steps")]
    tied = sum(settings["sim_lr"] is None for settings in shooting)
    assert 0.35 < tied / len(shooting) < 0.65
    assert all(1e-4 <= s["sim_lr"] <= 1 for s in shooting if s["sim_lr"] is not None)


def test_tuning_score_is_the_cost_averaged_over_the_budget():
    assert score(rows_of([4.0, 2.0]), budget=10) == pytest.approx(
        (4.0 * 100 + 2.0) / 101
    )  # 2.0 is measured only at episode 10
    assert score([], budget=10) == math.inf
    assert score(rows_of([4.0, 2.0, 0.0]), budget=10) == score(rows_of([4.0, 2.0]), budget=10)  # past it


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args], cwd=cwd, capture_output=True, text=True, timeout=400
    )


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_reproduce_pendulum_end_to_end_then_resume_skips_every_run(tmp_path):
    out = tmp_path / "pendulum"
    # The smallest budget in which every method fits an iteration (adaptive α: 2P + 2Q + 1 = 29).
    budget = max(PENDULUM.config(m, 0, 10**6).episodes_per_iteration for m in PENDULUM.methods)
    args = (
        "reproduce",
        "pendulum",
        "--seeds",
        "1",
        "--budget",
        str(budget),
        "--jobs",
        "1",
        "--out",
        str(out),
    )
    first = run_cli(*args, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["methods"]) == set(PENDULUM.methods) - {"gd_sim"}
    assert set(summary["references"]) == {"gd_sim"}
    assert summary["threshold"] == 3.0 and summary["rig_threshold"] == 1.0 and summary["budget"] == budget
    assert "5 consecutive measurements" in summary["rule"]
    for method, entry in summary["methods"].items():
        per_iteration = PENDULUM.config(method, 0, budget).episodes_per_iteration
        assert entry["seeds"] == [0]
        assert budget - per_iteration < entry["episodes"][0] <= budget, method  # exact: never past it
        assert len(entry["episodes_to_threshold"]) == 1 and entry["final_cost"][0] > 0
        assert entry["rig"]["final_cost"][0] > 0 and len(entry["rig"]["curve"]["median"]) == 201
        rows = (out / "runs" / method / "seed0" / "log.jsonl").read_text().splitlines()
        assert len(rows) == entry["iterations"][0]
    reference = summary["references"]["gd_sim"]
    assert reference["drs_steps"] == PENDULUM.budget_of("gd_sim", budget) and reference["real_episodes"] == 0
    assert reference["deploy_episodes"] == [PENDULUM.deploy_episodes] and reference["cost"][0] > 0
    pretrained = json.loads((out / "runs" / "guided_pretrained" / "seed0" / "config.json").read_text())
    assert pretrained["init_from"] == str(out / "runs" / "gd_sim" / "seed0")
    assert (out / "results.md").read_text().startswith("### Pendulum")
    assert (out / "learning_curves.html").stat().st_size > 1000
    assert (out / "rig_cost_curves.html").stat().st_size > 1000
    second = run_cli(*args, cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    again = json.loads((out / "summary.json").read_text())
    assert again["methods"] == summary["methods"]
    (out / "summary.json").unlink()
    shutil.rmtree(out / "runs" / "vanilla")
    partial = run_cli(*args, "--summary-only", cwd=tmp_path)
    assert partial.returncode == 0, partial.stderr
    assert "(1 not finished)" in partial.stderr
    only = json.loads((out / "summary.json").read_text())
    assert only["methods"] == {m: e for m, e in summary["methods"].items() if m != "vanilla"}
    assert not (out / "runs" / "vanilla").exists()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_tune_runs_equal_budgets_skips_a_saturated_seed_and_scores_sim_only_by_deployment(tmp_path):
    out = tmp_path / "tuning"
    flags = ("--configs", "2", "--seeds", "1", "--jobs", "1", "--out", str(out))
    pretrained = run_cli(
        "tune", "pendulum", "--method", "guided_pretrained", "--budget", "30", *flags, cwd=tmp_path
    )
    assert pretrained.returncode == 0, pretrained.stderr
    assert "rejected seeds 1000 (100% saturated)" in pretrained.stderr
    report = json.loads((out / "pendulum-guided_pretrained.json").read_text())
    assert report["seeds"] == [1001] and report["rejected_seeds"] == [{"seed": 1000, "saturated_share": 1.0}]
    runs = out / "runs" / "pendulum-guided_pretrained"
    assert report["starts"] == [
        {
            "seed": 1001,
            "directory": str(runs / "pretrain-seed1001"),
            "deployed_cost": json.loads((runs / "pretrain-seed1001" / "deployment.json").read_text())["cost"],
        }
    ]
    for candidate in report["candidates"]:
        config = json.loads((runs / f"{candidate['candidate']}-seed1001" / "config.json").read_text())
        assert config["init_from"] == str(runs / "pretrain-seed1001") and config["episodes_budget"] == 30
    sim_only = run_cli("tune", "pendulum", "--method", "gd_sim", "--budget", "20", *flags, cwd=tmp_path)
    assert sim_only.returncode == 0, sim_only.stderr
    report = json.loads((out / "pendulum-gd_sim.json").read_text())
    assert report["budget_unit"] == "DRS steps" and "deployed cost" in report["score"]
    for candidate in report["candidates"]:
        deployed = json.loads(
            (
                out / "runs" / "pendulum-gd_sim" / f"{candidate['candidate']}-seed1001" / "deployment.json"
            ).read_text()
        )
        assert candidate["per_seed"] == [deployed["cost"]] and deployed["drs_steps"] == 20
    assert [
        candidate["settings"]["optimizer"]
        for candidate in sorted(report["candidates"], key=lambda c: c["candidate"])
    ] == ["adam", "sgd"]
    budgets = json.loads((out / "budgets.json").read_text())
    assert {key: (entry["configurations"], entry["runs"]) for key, entry in budgets.items()} == {
        "pendulum-guided_pretrained": (2, 2),
        "pendulum-gd_sim": (2, 2),
    }
    refused = run_cli("tune", "pendulum", "--method", "guided_alpha1", *flags, cwd=tmp_path)
    assert refused.returncode == 2 and "guided's tuned settings at alpha = 1" in refused.stderr


def test_execution_flags_are_checked_at_the_boundary():
    with pytest.raises(ConfigError, match="--retries = -1 is invalid"):
        ReproduceCommand(retries=-1)
    with pytest.raises(ConfigError, match=r"--ray-address 127\.0\.0\.1:6379 needs --executor ray"):
        TuneCommand(ray_address="127.0.0.1:6379")
    with pytest.raises(ConfigError, match="--jobs = 0 is invalid"):
        TuneCommand(jobs=0)
    assert ReproduceCommand(jobs=3, retries=0).execution == Execution(jobs=3, retries=0)


def test_ray_executor_without_ray_exits_2_naming_the_extra(tmp_path):
    script = (
        "import sys; sys.modules['ray'] = None; from app.cli import main; "
        "sys.exit(main(['reproduce', 'pendulum', '--executor', 'ray']))"
    )
    result = subprocess.run(
        [sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2
    assert result.stderr == (
        'ges-drs reproduce pendulum: --executor ray: Ray is not installed: pip install -e ".[cluster]"\n'
    )
    assert not (tmp_path / "results").exists()


def test_the_pool_settings_pick_the_pool_and_name_a_bad_value():
    assert type(make_pool(PoolSettings(workers=1))) is ProcessPool
    with pytest.raises(ValueError, match=r"pool kind 'dask' is invalid: must be one of process, ray"):
        PoolSettings(kind="dask")
    with pytest.raises(ValueError, match=r"workers = 0 is invalid: must be an integer >= 1"):
        PoolSettings(workers=0)
    assert Execution(jobs=2, workers=1).pool(1) == PoolSettings(workers=1)
    assert Execution(jobs=2).pool(1) == PoolSettings(workers=1) and Execution().pool(None).workers is None


def costs_of(rows: list[dict]) -> list[tuple[int, int, float]]:
    return [(row["iteration"], row["episodes"], row["cost"]) for row in rows]


@pytest.mark.timeout(300)
def test_local_executor_retries_killed_workers_but_not_runs_that_raise(tmp_path, monkeypatch):
    specs = [tiny_pendulum_run(name, tmp_path / name) for name in (DIES_ONCE, DIES_ALWAYS, RAISES)]
    events = []
    results = run_all(specs, Execution(jobs=2, retries=1), events.append, execute=scripted_execute)
    by_name = {result.spec.method: result for result in results}
    assert sorted(event.spec.method for event in events if isinstance(event, RunRetry)) == [
        DIES_ALWAYS,
        DIES_ONCE,
    ]
    assert isinstance(by_name[DIES_ALWAYS], RunFailure) and "died 2 times" in by_name[DIES_ALWAYS].error
    assert isinstance(by_name[RAISES], RunFailure) and "raises on purpose" in by_name[RAISES].error
    assert [attempts_of(spec.directory) for spec in specs] == [2, 2, 1]
    survivor = by_name[DIES_ONCE]
    assert isinstance(survivor, RunOutcome)
    # It resumed: the iteration its killed worker checkpointed stands as written, then the run went on to
    # the same costs as a run never interrupted.
    lines = log_lines(survivor.spec)
    assert lines[:1] == (survivor.spec.directory / FIRST_ATTEMPT_LOG).read_text().splitlines()
    reference = execute_run(tiny_pendulum_run("reference", tmp_path / "reference"))
    assert len(lines) == 2 and costs_of(survivor.rows) == costs_of(reference.rows)


@pytest.mark.timeout(300)
def test_interrupted_local_sweep_skips_finished_runs_and_continues_partial_ones(tmp_path, monkeypatch):
    finished, partial = (tiny_pendulum_run("vanilla", tmp_path / f"seed{seed}", seed) for seed in (0, 1))
    leave_interrupted(finished, partial)
    finished_log = finished.directory / "log.jsonl"
    finished_lines, finished_mtime = log_lines(finished), finished_log.stat().st_mtime_ns
    partial_lines = log_lines(partial)
    assert len(finished_lines) == 2 and len(partial_lines) == 1
    results = run_all([finished, partial], Execution(jobs=2), lambda _: None)
    outcomes = {result.spec.seed: result for result in results}
    assert outcomes[0].skipped and not outcomes[1].skipped
    assert finished_log.stat().st_mtime_ns == finished_mtime and log_lines(finished) == finished_lines
    assert log_lines(partial)[:1] == partial_lines and len(log_lines(partial)) == 2
    assert [row["iteration"] for row in outcomes[1].rows] == [0, 1]


def test_a_sweep_run_again_reports_its_finished_runs_without_running_them(tmp_path, monkeypatch):
    finished, partial = (tiny_pendulum_run("vanilla", tmp_path / f"seed{seed}", seed) for seed in (0, 1))
    leave_interrupted(finished, partial)
    outcome = finished_outcome(finished)
    assert (
        outcome is not None
        and outcome.skipped
        and outcome.rows == RunDirectory(finished.directory).read_log()
    )
    assert finished_outcome(partial) is None  # its budget is not spent
    other = dataclasses.replace(finished, config=finished.config.replace(sigma=finished.config.sigma * 2))
    assert finished_outcome(other) is None  # other settings: execute_run says so
    handed = []

    def recording_run_all(specs, execution, report):
        handed.extend(spec.seed for spec in specs)
        return run_all(specs, execution, report)

    monkeypatch.setattr("app.experiments.sweep.run_all", recording_run_all)
    outcomes, failures = run_with_progress([finished, partial], Execution(jobs=1))
    assert handed == [1] and not failures
    by_seed = {result.spec.seed: result for result in outcomes}
    assert by_seed[0].rows == outcome.rows and [row["iteration"] for row in by_seed[1].rows] == [0, 1]
