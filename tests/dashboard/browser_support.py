"""Shared by the browser tests: ``ges-drs dashboard`` in a subprocess on a free port, Debian's Chromium
through Playwright, and finding viser's widgets on the page. Every page only ever contacts 127.0.0.1."""

from __future__ import annotations

import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from app.run_dir import RunDirectory
from benchmarks.dashboard import CHROMIUM_ARGS  # noqa: F401  (conftest takes it from here)
from tests.support import free_port

CHROMIUM = Path("/usr/bin/chromium")
START_S = 120.0  # import JAX and viser, compile the first iteration
ROWS_S = 45.0  # a change must show in the log within a few iterations (~1 s each beside the browser)


def ges_drs() -> str:
    return shutil.which("ges-drs") or str(Path(sys.executable).parent / "ges-drs")


# The replay the browser tests' dashboards start with: frozen. Chromium here draws WebGL in software, and
# a moving scene (redrawn at every scene update) took its page from ~57 to 5-10 frames a second beside
# training on 2 cores; input events wait for frames, so a click or a screenshot then waited 30 s on a
# loaded CI machine. A frozen scene is still drawn whenever its content changes. No test reads the motion.
FROZEN_REPLAY = 0.0


class DashboardProcess:
    """``ges-drs dashboard ARGS`` with its stdout lines collected by a reader thread."""

    def __init__(self, runs_dir: Path, *args: str, replay_speed: float = FROZEN_REPLAY):
        self.runs_dir, self.port = runs_dir, free_port()
        command = [ges_drs(), "dashboard", "--port", str(self.port), "--runs-dir", str(runs_dir), *args]
        command += ["--replay-speed", str(replay_speed)]
        self.process = subprocess.Popen(
            command,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.output: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        self.url = self.wait_for_line(lambda line: line.startswith("http://")).strip()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.output.append(line)
            self.lines.put(line)

    def wait_for_line(self, matches, timeout: float = START_S) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                if self.process.poll() is not None:
                    break
                continue
            if matches(line):
                return line
        raise AssertionError("ges-drs dashboard did not print the expected line:\n" + "".join(self.output))

    def rows(self) -> list[dict]:
        """The log rows of the first run the dashboard started (without a last line the trainer is still
        writing: ``RunDirectory.read_log`` leaves a half-written one out)."""
        logs = sorted(self.runs_dir.glob("*/log.jsonl"))
        return RunDirectory(logs[0].parent).read_log() if logs else []

    def wait_for_rows(self, predicate, timeout: float = ROWS_S) -> list[dict]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            rows = self.rows()
            if predicate(rows):
                return rows
            time.sleep(0.2)
        raise AssertionError(f"log never satisfied the condition; last row: {self.rows()[-1:]}")

    def stop(self) -> None:
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=10)
        assert self.process.returncode == 0, "".join(self.output)


def open_page(browser, url: str, width: int = 1280, height: int = 760):
    page = browser.new_page(viewport={"width": width, "height": height})
    page.set_default_timeout(60_000)  # a click waits for a frame, which a loaded 2-core machine delays
    # Nothing but the dashboard itself may be contacted.
    page.route(
        "**/*", lambda route: route.continue_() if "//127.0.0.1:" in route.request.url else route.abort()
    )
    page.goto(url)
    page.get_by_text("Strategy", exact=True).wait_for(timeout=60_000)
    return page


def text_field(page, label: str):
    """The text box of the widget labelled ``label``: the number box beside a slider (whose own input is
    hidden), or a text input (which viser renders without the id its label points to)."""
    return page.locator(
        f"xpath=//label[normalize-space()='{label}']/ancestor::div[.//input][1]//input[not(@type='hidden')]"
    )


def alpha_field(page):
    return text_field(page, "α")


def type_into(field, text: str) -> None:
    field.fill(text)
    field.press("Tab")
