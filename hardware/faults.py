"""Fault injection for the emulator: what can go wrong on a rig, each fired by chance or on a trigger.

A spec is ``KIND:p=P`` (each reply, independently, with probability P), ``KIND:after=N`` (once, on the
N-th reply, counted from 1 since the emulator started), or both, plus ``seconds=S`` where the kind takes
a duration: ``delay:p=0.05,seconds=0.2``, ``disconnect:after=300,seconds=1``. The draws come from a
generator seeded with the emulator's seed, separate from the plant's noise, so faults are reproducible
and do not change the physics.
"""

from __future__ import annotations

import math
import random
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

FAULT_KINDS: dict[str, str] = {
    "drop": "the reply is not sent",
    "corrupt": "one byte of the reply is flipped, so its CRC fails",
    "delay": "the reply is sent `seconds` later (default 0.2 s); later replies overtake it",
    "duplicate": "the reply is sent twice",
    "garbage": "1 to 16 random bytes are sent before the reply",
    "stuck": "the sensor freezes: the angle and velocity keep their values until the next RESET",
    "disconnect": "the pty closes and a new one opens `seconds` later (default 1 s)",
    "fault": "the device latches its FAULT flag and cuts the current until CLEAR",
}
DEFAULT_SECONDS = {"delay": 0.2, "disconnect": 1.0}
MAX_GARBAGE_BYTES = 16


@dataclass(frozen=True)
class FaultSpec:
    """One fault: its kind, its chance per reply and/or the reply that triggers it, its duration."""

    kind: str
    probability: float = 0.0
    after: int | None = None
    seconds: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; valid kinds: {', '.join(FAULT_KINDS)}")
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"fault {self.kind}: p must be in [0, 1], got {self.probability!r}")
        if self.after is not None and self.after < 1:
            raise ValueError(f"fault {self.kind}: after must be an integer >= 1, got {self.after!r}")
        if self.probability == 0.0 and self.after is None:
            raise ValueError(f"fault {self.kind}: give p=PROBABILITY (per reply) or after=N (the N-th reply)")
        if self.seconds is not None:
            if self.kind not in DEFAULT_SECONDS:
                raise ValueError(f"fault {self.kind} takes no seconds; only {', '.join(DEFAULT_SECONDS)} do")
            if not (math.isfinite(self.seconds) and self.seconds >= 0):
                raise ValueError(
                    f"fault {self.kind}: seconds must be a finite number >= 0, got {self.seconds!r}"
                )

    @property
    def duration_s(self) -> float:
        return self.seconds if self.seconds is not None else DEFAULT_SECONDS.get(self.kind, 0.0)

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """``KIND:key=value,key=value`` with keys ``p``, ``after`` and ``seconds``."""
        kind, _, options = text.strip().partition(":")
        values: dict[str, float | int] = {}
        for option in filter(None, (part.strip() for part in options.split(","))):
            key, equals, value = option.partition("=")
            if not equals or key not in ("p", "after", "seconds"):
                raise ValueError(f"fault {text!r}: expected p=..., after=... or seconds=..., got {option!r}")
            try:
                values[key] = int(value) if key == "after" else float(value)
            except ValueError as error:
                raise ValueError(f"fault {text!r}: {key} must be a number, got {value!r}") from error
        after, seconds = values.get("after"), values.get("seconds")
        return cls(
            kind,
            float(values.get("p", 0.0)),
            None if after is None else int(after),
            None if seconds is None else float(seconds),
        )


class FaultInjector:
    """Decides, reply by reply, which faults fire; counts what it fired."""

    def __init__(self, specs: Sequence[FaultSpec], seed: int):
        self.specs = tuple(specs)
        self.replies = 0
        self.fired: Counter[str] = Counter()
        self._random = random.Random(seed)

    def faults_for_next_reply(self) -> dict[str, FaultSpec]:
        """The faults that fire on the next reply, by kind. Every probabilistic spec draws every time, so
        one spec's draws never depend on another's."""
        self.replies += 1
        firing: dict[str, FaultSpec] = {}
        for spec in self.specs:
            by_chance = spec.probability > 0 and self._random.random() < spec.probability
            if by_chance or spec.after == self.replies:
                firing.setdefault(spec.kind, spec)
                self.fired[spec.kind] += 1
        return firing

    def corrupt(self, frame: bytes) -> bytes:
        """``frame`` with one byte changed."""
        index = self._random.randrange(len(frame))
        changed = bytearray(frame)
        changed[index] ^= self._random.randrange(1, 256)
        return bytes(changed)

    def garbage(self) -> bytes:
        return bytes(self._random.randrange(256) for _ in range(self._random.randint(1, MAX_GARBAGE_BYTES)))
