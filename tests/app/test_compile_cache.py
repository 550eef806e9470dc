"""The persistent compilation cache: under the user's cache directory, small programs included, read back
by the next process, off with GES_DRS_COMPILE_CACHE=off, and shared with a sweep's worker processes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

PROGRAM = """
import jax, jax.numpy as jnp
from app.compile_cache import enable_compilation_cache
hits = []
def listen(event, **_):
    if "cache_hits" in event:
        hits.append(event)
jax.monitoring.register_event_listener(listen)
print(enable_compilation_cache())
jax.jit(lambda x: jnp.sin(x) * 2.0 + 1.0)(jnp.ones(3)).block_until_ready()
print(len(hits))
"""


def run(environment: dict[str, str]) -> tuple[str, int]:
    result = subprocess.run(
        [sys.executable, "-c", PROGRAM],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **environment},
        check=True,
    )
    directory, hits = result.stdout.split()
    return directory, int(hits)


def test_a_second_process_reads_the_programs_the_first_compiled(tmp_path):
    environment = {"XDG_CACHE_HOME": str(tmp_path), "GES_DRS_COMPILE_CACHE": ""}
    directory, first_hits = run(environment)
    assert directory == str(tmp_path / "ges-drs" / "jax")
    assert first_hits == 0 and any((tmp_path / "ges-drs" / "jax").iterdir())  # a tiny program is cached too
    assert run(environment)[1] >= 1


def test_the_cache_can_be_switched_off_or_moved(tmp_path):
    assert run({"GES_DRS_COMPILE_CACHE": "off"}) == ("None", 0)
    assert run({"GES_DRS_COMPILE_CACHE": str(tmp_path / "elsewhere")})[0] == str(tmp_path / "elsewhere")


SWEEP = """
import sys
from pathlib import Path
from app.compile_cache import enable_compilation_cache
from app.experiments.executors import Execution, run_all
from tests.support import tiny_pendulum_run

if __name__ == "__main__":
    print(enable_compilation_cache())
    out = Path(sys.argv[1])
    specs = [tiny_pendulum_run(name, out / name) for name in ("a", "b")]
    results = run_all(specs, Execution(jobs=2), lambda event: None)
    print(*(type(result).__name__ for result in results))
"""


def test_a_sweeps_worker_processes_share_the_commands_cache(tmp_path):
    """The two runs compile in spawned workers, never in the command's process: their programs land in
    the command's cache only if each worker is pointed at it."""
    script = tmp_path / "sweep.py"
    script.write_text(SWEEP)
    cache = tmp_path / "cache"
    result = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "runs")],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=REPO,
        env={**os.environ, "GES_DRS_COMPILE_CACHE": str(cache), "PYTHONPATH": str(REPO)},
        check=True,
    )
    assert result.stdout.split() == [str(cache), "RunOutcome", "RunOutcome"]
    assert len(list(cache.iterdir())) >= 5, "the workers cached no programs in the command's directory"
