"""The dashboard's cost to training, and its responsiveness (``python -m benchmarks.dashboard``).

- iterations/s of the headless trainer (writing a run directory, as ``ges-drs train`` does), of the
  dashboard serving no browser, and of the dashboard serving one connected Chromium page (the issue's
  target: >= 80 % of headless);
- the same with the replay frozen (speed 0: no scene updates, so the browser stops redrawing);
- scene replay updates/s while the browser is connected (target: >= 30);
- the latency of a GUI change: α typed into the page until the first iteration that records it, in
  seconds and in iterations (1 = the iteration after the one in flight when it was typed).

Everything runs in this process but the browser, on the dashboard's defaults (or ``--env mass-spring``).
The browser renders WebGL in software here (``--use-angle=swiftshader``), so on a machine without a GPU
its rendering competes with training for the CPU, which a laptop's GPU would take off it.
"""

from __future__ import annotations

import json as json_module
import socket
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from app.config import Env, RobotName
from app.errors import ConfigError
from benchmarks.timing import markdown_table

# Debian's Chromium headless, WebGL in software, no background traffic; the browser tests use it too.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
ALPHA_BOX = "xpath=//label[normalize-space()='α']/ancestor::div[.//input][1]//input[not(@type='hidden')]"
TYPED_ALPHA = 0.3
WAIT_S = 300.0


@dataclass(frozen=True)
class DashboardBenchmark:
    """Training iterations/s served vs headless, scene updates/s, and GUI-change latency."""

    env: Env = "pendulum"
    """The environment (the dashboard's defaults otherwise: Guided-ES, its default backend)."""
    robot: RobotName = "robotB"
    """The mass-spring robot."""
    iterations: int = 30
    """Iterations timed in each setting, after the warm-up."""
    warmup: int = 3
    """Iterations run before timing (compilation, worker processes)."""
    chromium: Path = Path("/usr/bin/chromium")
    """The browser to connect (Debian's chromium package)."""
    screenshot: Path | None = None
    """Also save a screenshot of the page here (docs/dashboard.png is the README's)."""
    json: bool = False
    """Print JSON instead of a table."""

    def __post_init__(self) -> None:
        for name in ("iterations", "warmup"):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name} = {getattr(self, name)} is invalid: must be an integer >= 1")
        if not self.chromium.exists():
            raise ConfigError(
                f"--chromium = {self.chromium} does not exist: install Debian's chromium package"
            )


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _headless_rate(config, runs_dir: Path, benchmark: DashboardBenchmark) -> float:
    from app.trainer import Trainer

    trainer = Trainer.create(config, runs_dir / "headless")
    try:
        for _ in range(benchmark.warmup):
            trainer.step()
        start = time.perf_counter()
        for _ in range(benchmark.iterations):
            trainer.step()
        return benchmark.iterations / (time.perf_counter() - start)
    finally:
        trainer.close()


def _served_rate(dashboard, iterations: int) -> tuple[float, float]:
    """(iterations/s, scene updates/s) over the next ``iterations`` iterations of the running session."""
    session = dashboard.session
    done = len(session.snapshot().runs[-1].costs)
    start, updates = time.perf_counter(), dashboard.scene.updates_sent
    session.wait_until(lambda s: len(s.runs[-1].costs) >= done + iterations, WAIT_S)
    seconds = time.perf_counter() - start
    return iterations / seconds, (dashboard.scene.updates_sent - updates) / seconds


def _change_latency(page, session) -> tuple[float, float, int]:
    """(seconds to the session, seconds to the first record, iterations) for α typed into the page."""
    in_flight = len(session.snapshot().runs[-1].costs)  # index of the iteration running now
    box = page.locator(ALPHA_BOX)
    box.fill(str(TYPED_ALPHA))
    typed = time.perf_counter()
    box.press("Tab")
    session.wait_until(lambda s: s.config.alpha == TYPED_ALPHA, WAIT_S)
    committed = time.perf_counter() - typed
    run_dir = session.snapshot().runs[-1].path

    def recorded(_snapshot) -> bool:
        return any(row["alpha"] == TYPED_ALPHA for row in _log(run_dir))

    session.wait_until(recorded, WAIT_S)
    seconds = time.perf_counter() - typed
    first = next(row["iteration"] for row in _log(run_dir) if row["alpha"] == TYPED_ALPHA)
    return committed, seconds, first - in_flight


def _log(run_dir: Path) -> list[dict]:
    from app.run_dir import RunDirectory

    return RunDirectory(run_dir).read_log()


def measure(benchmark: DashboardBenchmark) -> dict[str, float]:
    from playwright.sync_api import sync_playwright

    from app.dashboard import Dashboard, TrainingSession
    from app.dashboard.choices import DASHBOARD_DEFAULTS

    config = DASHBOARD_DEFAULTS.replace(env=benchmark.env, robot=benchmark.robot)
    with tempfile.TemporaryDirectory() as directory:
        runs_dir = Path(directory)
        results = {"headless_iterations_per_s": _headless_rate(config, runs_dir, benchmark)}
        session = TrainingSession(config, runs_dir / "served", autostart=True)
        dashboard = Dashboard(session, port=_free_port())
        dashboard.start()
        try:
            session.wait_until(lambda s: s.runs and len(s.runs[-1].costs) >= benchmark.warmup, WAIT_S)
            results["served_no_browser_iterations_per_s"] = _served_rate(dashboard, benchmark.iterations)[0]
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(
                    executable_path=str(benchmark.chromium), args=CHROMIUM_ARGS
                )
                page = browser.new_page(viewport={"width": 1400, "height": 800})
                page.goto(dashboard.url)
                page.get_by_text("Strategy", exact=True).wait_for(timeout=WAIT_S * 1000)
                time.sleep(3.0)  # the page has the plotly bundle and the scene; the first redraws are done
                rate, updates = _served_rate(dashboard, benchmark.iterations)
                results["served_one_browser_iterations_per_s"] = rate
                results["scene_updates_per_s"] = updates
                dashboard.scene.speed = 0.0
                results["served_frozen_replay_iterations_per_s"] = _served_rate(
                    dashboard, benchmark.iterations
                )[0]
                dashboard.scene.speed = 1.0
                committed, seconds, iterations = _change_latency(page, session)
                results["gui_change_to_session_s"] = committed
                results["gui_change_to_record_s"] = seconds
                results["gui_change_to_record_iterations"] = iterations
                if benchmark.screenshot is not None:
                    _screenshot(dashboard, page, benchmark.screenshot)
                browser.close()
        finally:
            dashboard.stop()
    return results


def _screenshot(dashboard, page, path: Path) -> None:
    """The page with the overlay on, so that the picture shows the sim-to-real ghost too."""
    dashboard.scene.overlay = True
    # viser's notice that WebGL runs in software is true here and beside the point in the README.
    for close in page.locator(".mantine-Notification-closeButton").all():
        close.click()
    time.sleep(3.0)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))


def run(benchmark: DashboardBenchmark) -> int:
    results = measure(benchmark)
    headless = results["headless_iterations_per_s"]
    if benchmark.json:
        print(
            json_module.dumps(
                {"config": {**asdict(benchmark), "chromium": str(benchmark.chromium)}, **results}
            )
        )
        return 0
    rows = [
        ["headless trainer, iterations/s", f"{headless:.2f}", ""],
        [
            "dashboard, no browser, iterations/s",
            _share(results["served_no_browser_iterations_per_s"], headless),
            "",
        ],
        [
            "dashboard + 1 browser, iterations/s",
            _share(results["served_one_browser_iterations_per_s"], headless),
            ">= 80 %",
        ],
        [
            "dashboard + 1 browser, replay frozen",
            _share(results["served_frozen_replay_iterations_per_s"], headless),
            "",
        ],
        ["scene replay updates/s", f"{results['scene_updates_per_s']:.1f}", ">= 30"],
        ["GUI change -> session, s", f"{results['gui_change_to_session_s']:.2f}", ""],
        ["GUI change -> first record, s", f"{results['gui_change_to_record_s']:.2f}", ""],
        [
            "GUI change -> first record, iterations",
            str(results["gui_change_to_record_iterations"]),
            "1 = next",
        ],
    ]
    label = benchmark.env if benchmark.env == "pendulum" else f"mass-spring {benchmark.robot}"
    print(
        f"dashboard on {label} (Guided-ES, the dashboard's defaults), {benchmark.iterations} iterations each"
    )
    print(markdown_table(["measure", "value", "target"], rows))
    return 0


def _share(rate: float, headless: float) -> str:
    return f"{rate:.2f} ({100 * rate / headless:.0f} %)"


if __name__ == "__main__":
    import tyro

    sys.exit(run(tyro.cli(DashboardBenchmark)))
