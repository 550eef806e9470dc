"""A classroom of viewers (``ges-drs bench classroom --viewers 100``): what they cost training, and what each
of them receives.

The dashboard runs in this process on its defaults; the viewers (``benchmarks.viewers``) in another, on
127.0.0.1, speaking viser's websocket protocol as a browser does, plus one that never reads. Phases, all
in one run so that they share the machine's load:

1. no viewer: iterations/s;
2. the viewers connect: not timed, until each has its control panel and its first windows (the scene and
   plotly.js) are through (the seconds this took are printed);
3. early: iterations/s, and per viewer its scene updates/s and bytes/s;
4. late, once the run has done ``--late-iterations``: the same again, to show that the traffic stays flat
   as the curves grow;
5. the viewers leave: iterations/s with none again (the machine's drift between 1 and 5).

The server's resident memory is read at 3 and 4. Viewers run on the same CPU here, which a classroom's
laptops would not: their process's CPU time is printed too.
"""

from __future__ import annotations

import json as json_module
import os
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from app.config import Env, RobotName
from app.errors import ConfigError
from benchmarks.timing import markdown_table

WAIT_S = 900.0
SETTLE_S = 3.0  # after the viewers left: the server has closed their connections
# After the viewers connected, the early phase waits until their first windows are through (plotly.js
# alone is 3.6 MB to each): until a second brings them less than this each, against ~35 kB/s steady.
REPLAYED_BYTES_PER_S = 200_000
REPLAY_WAIT_S = 120.0


@dataclass(frozen=True)
class ClassroomBenchmark:
    """Training iterations/s with and without viewers; per viewer scene updates/s and bytes/s."""

    viewers: int = 100
    """Reading viewers (one more connects and never reads)."""
    env: Env = "pendulum"
    """The environment (the dashboard's defaults otherwise)."""
    robot: RobotName = "robotB"
    """The mass-spring robot."""
    iterations: int = 20
    """Iterations timed in each phase."""
    warmup: int = 3
    """Iterations before the first phase (compilation)."""
    late_iterations: int = 200
    """The run's length at which the late phase starts."""
    json: bool = False
    """Print JSON instead of a table."""

    def __post_init__(self) -> None:
        for name in ("viewers", "iterations", "warmup"):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name} = {getattr(self, name)} is invalid: must be an integer >= 1")
        if self.late_iterations < self.warmup + 2 * self.iterations:
            raise ConfigError(
                f"--late-iterations = {self.late_iterations} is invalid: must be >= --warmup + 2 x "
                f"--iterations = {self.warmup + 2 * self.iterations}"
            )


def resident_mb() -> float:
    """This process's resident memory (the server's, with JAX and the trainer)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def thread_cpu_seconds(native_id: int) -> float:
    """User + system CPU seconds of one thread of this process (Linux /proc); NaN once it has ended (a
    thread that died of an exception, which the output then shows)."""
    try:
        fields = Path(f"/proc/self/task/{native_id}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def dashboard_threads(dashboard) -> dict[str, int]:
    """The native ids of the threads whose CPU the classroom costs: viser's event loop (every viewer's
    encoding and sends), the training thread, the scene's and the refresher's."""
    wanted = {"training-session": "training", "scene-replay": "scene", "dashboard-refresher": "refresher"}
    threads = {wanted[t.name]: t.native_id for t in threading.enumerate() if t.name in wanted}
    threads["event loop"] = dashboard.server._websock_server._server_thread.native_id
    return threads


def _cpu(threads: dict[str, int]) -> dict[str, float]:
    return {name: thread_cpu_seconds(native_id) for name, native_id in threads.items()}


def _iterations(session) -> int:
    snapshot = session.snapshot()
    return len(snapshot.runs[-1].costs) if snapshot.runs else 0


def _rate(session, iterations: int) -> float:
    """Iterations/s over the next ``iterations`` iterations of the running session."""
    done = _iterations(session)
    start = time.perf_counter()
    session.wait_until(lambda s: len(s.runs[-1].costs) >= done + iterations, WAIT_S)
    return iterations / (time.perf_counter() - start)


def _quiet_phase(session, iterations: int, threads: dict[str, int]) -> dict:
    cpu_before, start = _cpu(threads), time.perf_counter()
    rate = _rate(session, iterations)
    seconds = time.perf_counter() - start
    return {
        "iterations_per_s": rate,
        "thread_cpu_share": {
            name: (spent - cpu_before[name]) / seconds for name, spent in _cpu(threads).items()
        },
    }


def _viewer_phase(dashboard, viewers, iterations: int, threads: dict[str, int]) -> dict:
    """Iterations/s, the threads' CPU shares and per-viewer rates over the next ``iterations``."""
    from app.dashboard.broadcast import encoder_counts
    from benchmarks.viewers import process_cpu_seconds

    session = dashboard.session
    start_time, start_counts, _, _ = viewers.counts()
    cpu_before, ticks_before = _cpu(threads), dashboard.scene.updates_sent
    viewers_cpu_before, encoded_before = (
        process_cpu_seconds(viewers.process.pid),
        encoder_counts(dashboard.server),
    )
    rate = _rate(session, iterations)
    end_time, end_counts, connected, failed = viewers.counts()
    seconds = end_time - start_time
    encoded = [
        after - before for after, before in zip(encoder_counts(dashboard.server), encoded_before, strict=True)
    ]
    cpu = {name: (spent - cpu_before[name]) / seconds for name, spent in _cpu(threads).items()}
    pairs = list(zip(start_counts, end_counts, strict=True))
    updates = [(end.scene_windows - start.scene_windows) / seconds for start, end in pairs]
    received = [(end.bytes - start.bytes) / seconds for start, end in pairs]
    by_type = {
        name: (size - start_counts[0].by_type.get(name, 0)) / seconds
        for name, size in end_counts[0].by_type.items()
    }
    return {
        "iterations_per_s": rate,
        "thread_cpu_share": cpu,
        "viewers_cpu_share": (process_cpu_seconds(viewers.process.pid) - viewers_cpu_before) / seconds,
        "scene_ticks_per_s": (dashboard.scene.updates_sent - ticks_before) / seconds,
        "windows_encoded_per_s": encoded[0] / seconds,
        "windows_sent_shared_per_s": encoded[1] / seconds,
        "scene_updates_per_s_min": min(updates),
        "scene_updates_per_s_median": statistics.median(updates),
        "bytes_per_s_median": statistics.median(received),
        "bytes_per_s_max": max(received),
        "first_viewer_bytes_per_s_by_type": by_type,
        "viewers_connected": connected,
        "viewer_errors": failed,
        "server_rss_mb": resident_mb(),
        "run_iterations": _iterations(session),
    }


def _wait_joined(dashboard, viewers, count: int) -> float:
    """Seconds until every viewer has its control panel (the server builds one per connection) and a
    second brings each less than ``REPLAYED_BYTES_PER_S`` (its initial replay, plotly.js and the scene,
    is through); at most ``REPLAY_WAIT_S``."""
    started = time.perf_counter()
    _, before, _, _ = viewers.counts()
    while time.perf_counter() - started < REPLAY_WAIT_S:
        time.sleep(1.0)
        _, after, _, _ = viewers.counts()
        received = max(end.bytes - start.bytes for start, end in zip(before, after, strict=True))
        if dashboard.client_count() >= count and received < REPLAYED_BYTES_PER_S:
            break
        before = after
    return time.perf_counter() - started


def measure(benchmark: ClassroomBenchmark) -> dict:
    from app.dashboard import Dashboard, PresenterGate, TrainingSession
    from app.dashboard.choices import DASHBOARD_DEFAULTS
    from benchmarks.dashboard import _free_port
    from benchmarks.viewers import ViewerProcess

    config = DASHBOARD_DEFAULTS.replace(env=benchmark.env, robot=benchmark.robot)
    with tempfile.TemporaryDirectory() as directory:
        session = TrainingSession(config, Path(directory), autostart=True)
        # As with --share-lan: the viewers are students, read-only (the presenter alone gets the
        # periodic refresh of the number boxes).
        dashboard = Dashboard(session, port=_free_port(), gate=PresenterGate.with_new_token())
        dashboard.start()
        results: dict = {}
        try:
            session.wait_until(lambda s: s.runs and len(s.runs[-1].costs) >= benchmark.warmup, WAIT_S)
            threads = dashboard_threads(dashboard)
            results["none_before"] = _quiet_phase(session, benchmark.iterations, threads)
            viewers = ViewerProcess(dashboard.port, benchmark.viewers)
            try:
                viewers.wait_connected(WAIT_S)
                results["join_s"] = _wait_joined(dashboard, viewers, benchmark.viewers + 1)
                results["control_panels"] = dashboard.client_count()
                results["early"] = _viewer_phase(dashboard, viewers, benchmark.iterations, threads)
                session.wait_until(lambda s: len(s.runs[-1].costs) >= benchmark.late_iterations, WAIT_S)
                results["late"] = _viewer_phase(dashboard, viewers, benchmark.iterations, threads)
            finally:
                viewers.stop()
            time.sleep(SETTLE_S)
            results["none_after"] = _quiet_phase(session, benchmark.iterations, threads)
        finally:
            dashboard.stop()
    return results


def run(benchmark: ClassroomBenchmark) -> int:
    results = measure(benchmark)
    if benchmark.json:
        print(json_module.dumps({"config": asdict(benchmark), **results}))
        return 0
    before, after = results["none_before"], results["none_after"]
    none = statistics.median([before["iterations_per_s"], after["iterations_per_s"]])
    early, late = results["early"], results["late"]
    viewers = benchmark.viewers
    rows = [
        [
            "iterations/s, no viewer, before / after (median)",
            f"{before['iterations_per_s']:.2f} / {after['iterations_per_s']:.2f} ({none:.2f})",
            "",
        ],
        [
            f"iterations/s, {viewers} viewers + 1 stalled, early / late",
            f"{early['iterations_per_s']:.2f} ({100 * early['iterations_per_s'] / none:.0f} %) / "
            f"{late['iterations_per_s']:.2f} ({100 * late['iterations_per_s'] / none:.0f} %)",
            ">= 80 %",
        ],
        [
            "scene updates/s per viewer, min / median (early)",
            f"{early['scene_updates_per_s_min']:.1f} / {early['scene_updates_per_s_median']:.1f}",
            ">= 20",
        ],
        [
            "scene updates/s per viewer, min / median (late)",
            f"{late['scene_updates_per_s_min']:.1f} / {late['scene_updates_per_s_median']:.1f}",
            ">= 20",
        ],
        [
            f"kB/s per viewer, median / max, early (iteration {early['run_iterations']})",
            f"{early['bytes_per_s_median'] / 1e3:.1f} / {early['bytes_per_s_max'] / 1e3:.1f}",
            "<= 50",
        ],
        [
            f"kB/s per viewer, median / max, late (iteration {late['run_iterations']})",
            f"{late['bytes_per_s_median'] / 1e3:.1f} / {late['bytes_per_s_max'] / 1e3:.1f}",
            "<= 50, flat",
        ],
        [
            "server RSS MB, early / late",
            f"{early['server_rss_mb']:.0f} / {late['server_rss_mb']:.0f}",
            "flat",
        ],
        [
            "scene ticks/s made by the server, early / late",
            f"{early['scene_ticks_per_s']:.1f} / {late['scene_ticks_per_s']:.1f}",
            "",
        ],
        [
            "broadcast windows encoded / sent from a shared encoding, per s (late)",
            f"{late['windows_encoded_per_s']:.0f} / {late['windows_sent_shared_per_s']:.0f}",
            "",
        ],
        [
            "viewers' process CPU s per s, early / late (here, not on a class's laptops)",
            f"{early['viewers_cpu_share']:.2f} / {late['viewers_cpu_share']:.2f}",
            "",
        ],
        ["control panels (viewers counted as clients)", str(results["control_panels"]), ""],
        [
            "seconds until all had joined (panels built, replays through)",
            f"{results['join_s']:.0f}",
            "",
        ],
    ]
    print(
        f"classroom: dashboard defaults on {benchmark.env}, {viewers} viewers + 1 that never reads, "
        f"{benchmark.iterations} iterations per phase"
    )
    print(markdown_table(["measure", "value", "target"], rows))
    print("\nCPU share of the server's threads (CPU seconds per second):")
    phases = {"none, before": before, "early": early, "late": late, "none, after": after}
    names = list(early["thread_cpu_share"])
    print(
        markdown_table(
            ["phase", *names],
            [[phase, *(f"{p['thread_cpu_share'][n]:.2f}" for n in names)] for phase, p in phases.items()],
        )
    )
    print("\nfirst viewer's traffic by message type, late (uncompressed kB/s):")
    for name, rate in sorted(late["first_viewer_bytes_per_s_by_type"].items(), key=lambda item: -item[1]):
        if rate >= 10:
            print(f"  {name:<36} {rate / 1e3:8.2f}")
    errors = early["viewer_errors"] + late["viewer_errors"]
    if errors:
        print(f"viewer errors: {errors[:5]}")
    return 0


if __name__ == "__main__":
    import tyro

    sys.exit(run(tyro.cli(ClassroomBenchmark)))
