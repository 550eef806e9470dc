"""Small timing helpers shared by the benchmarks: medians over repeats, compile time kept apart."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Timing:
    """Seconds of the first call (compilation included) and the median of the following ones."""

    first_call_s: float
    median_s: float

    def per_second(self, items: int) -> float:
        return items / self.median_s


def time_call(fn: Callable[[], object], repeats: int) -> Timing:
    """Time ``fn`` (which must block until its result is ready) once cold and ``repeats`` times warm."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    start = time.perf_counter()
    fn()
    first = time.perf_counter() - start
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return Timing(first_call_s=first, median_s=statistics.median(samples))


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(str(cell)) for cell in column) for column in zip(header, *rows, strict=True)]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(str(c).ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    separator = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), separator, *(line(r) for r in rows)])
