"""A one-line progress display for long runs: redrawn in place on a terminal, a line every 5 % otherwise."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    def __init__(self, total: int, *, stream: TextIO | None = None, width: int = 24):
        self.total = max(total, 1)
        self.stream = stream or sys.stderr
        self.width = width
        self.started = time.perf_counter()
        self.interactive = self.stream.isatty()
        self._next_report = 0

    def update(self, done: int, status: str) -> None:
        if not self.interactive and done < self._next_report and done < self.total:
            return
        self._next_report = done + max(1, self.total // 20)
        elapsed = time.perf_counter() - self.started
        filled = int(self.width * min(done, self.total) / self.total)
        bar = "#" * filled + "." * (self.width - filled)
        line = f"[{bar}] {done}/{self.total} {status} ({elapsed:.0f} s)"
        if self.interactive:
            self.stream.write("\r\x1b[K" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.interactive:
            self.stream.write("\n")
            self.stream.flush()
