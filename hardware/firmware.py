"""The device side of the rig protocol, over the pymunk plant of ``sims.reality.pendulum`` (or the C
firmware's Euler plant, ``hardware.host_plant``).

``EmulatedFirmware`` turns received bytes into reply frames; the caller passes the wall-clock time and
owns the I/O (``hardware.emulator`` runs it on a pty). Its clock counts plant substeps (1 ms each).

- Real time: the plant runs on the wall clock. ``advance_to(now)`` runs the substeps due, with the
  current latched by the last COMMAND, so between two events the physics is exact and needs no
  timer thread. Every reply samples the plant when it is made. The watchdog zeroes the current
  100 ms after the last COMMAND, at the substep where it expires.
- Lockstep: the clock advances one control step per COMMAND, after latching it, and the reply carries
  the measurement at the end of that step; replies to other requests repeat the last measurement, so
  the plant is measured once per step, like ``run_episode``. Silence freezes the plant, so the hazard
  the watchdog guards against (a motor driven while nobody listens) cannot arise: it never trips.

RESET puts the plant back at rest, hanging, and restarts the velocity noise: the ``k``-th RESET (from
0) uses the noise of episode ``k`` of ``RealityPendulum(gap, seed)`` (with the Euler plant, episode ``k``
of the C firmware's generator). It is instant, or in real time takes ``reset_seconds`` with RESETTING
set, as a real rig's routine would.

``firmware/src/firmware.c`` is the same state machine in C; the two answer every request alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hardware.errors import RigProtocolError
from hardware.host_plant import EulerPlant, SplitMixNormal
from hardware.parser import FrameParser
from hardware.protocol import (
    MESSAGE_CLASSES,
    PROTOCOL_VERSION,
    TIMESTAMP_MODULUS,
    Capability,
    Clear,
    Command,
    EStop,
    Frame,
    Hello,
    HelloAck,
    MessageType,
    Nack,
    NackCode,
    Ping,
    Reset,
    State,
    StateFlag,
    decode,
    encode,
    is_reply,
)
from sims.reality.pendulum import EpisodeSetup, episode_noise_seed
from sims.reality.pendulum_plant import PendulumPlant

PLANTS = ("pymunk", "euler")


@dataclass(frozen=True)
class FirmwareSettings:
    setup: EpisodeSetup  # the plant: the reality model at some gap
    seed: int = 0
    lockstep: bool = False
    max_current: float = 3.0  # A
    watchdog_s: float = 0.1
    reset_seconds: float = 0.0
    protocol_version: int = PROTOCOL_VERSION
    firmware_id: str = "ges-drs emulator"
    plant: str = "pymunk"  # one of PLANTS: the reality model, or the C firmware's Euler plant


class EmulatedFirmware:
    """A rig's firmware: protocol state machine, clamp, watchdog, e-stop, and the plant it drives."""

    def __init__(self, settings: FirmwareSettings, now: float):
        self.settings = settings
        if settings.plant not in PLANTS:
            raise ValueError(f"plant must be one of {', '.join(PLANTS)}, got {settings.plant!r}")
        plant_class = EulerPlant if settings.plant == "euler" else PendulumPlant
        self.plant = plant_class(settings.setup, self._noise(0))
        self.substep_s = self.plant.substep_dt
        self.resets = 0
        self.commands = 0
        self.estops = 0
        self.largest_command = 0.0  # the largest |current| a COMMAND asked for, A
        self.latched_current = 0.0
        self.estop_latched = False
        self.fault_latched = False
        self.watchdog_tripped = False
        self._origin = now
        self._substeps = 0
        self._watchdog_from: float | None = None  # time of the last COMMAND while the watchdog is armed
        self._resetting_until: float | None = None
        self._frozen: tuple[float, float] | None = None
        self._last_reading = self.plant.measure()
        self._parser = FrameParser()
        self._last_request: tuple[int, int] | None = None
        self._last_reply = b""

    @property
    def crc_errors(self) -> int:
        return self._parser.crc_errors

    def receive(self, data: bytes, now: float) -> list[bytes]:
        """The reply frames to every request completed by ``data``."""
        return [self.handle(frame, now) for frame in self._parser.feed(data)]

    def handle(self, frame: Frame, now: float) -> bytes:
        """The reply to one frame. A repeat of the last request (same type and seq) is a retransmission:
        it gets the same reply again and is not acted on twice. HELLO always starts afresh."""
        if frame.type != MessageType.HELLO and (frame.type, frame.seq) == self._last_request:
            return self._last_reply
        self.advance_to(now)
        reply = self._respond(frame, now)
        self._last_request = (frame.type, frame.seq)
        self._last_reply = encode(reply, frame.seq)
        return self._last_reply

    def advance_to(self, now: float) -> None:
        """Real time: run the plant up to ``now``, tripping the watchdog and finishing a RESET on the way."""
        if self.settings.lockstep:
            return
        if self._watchdog_from is not None and now - self._watchdog_from > self.settings.watchdog_s:
            self._run_to(self._substep_at(self._watchdog_from + self.settings.watchdog_s))
            self.latched_current = 0.0
            self.watchdog_tripped = True
            self._watchdog_from = None
        if self._resetting_until is not None and now >= self._resetting_until:
            self._run_to(self._substep_at(self._resetting_until))
            self._restart_plant()
        self._run_to(self._substep_at(now))

    def freeze_sensor(self) -> None:
        """Fault: angle and velocity stay at their present values until the next RESET."""
        self._frozen = self._reading()

    def raise_fault(self) -> None:
        """Fault: latch the FAULT flag and cut the current, as a driver fault would, until CLEAR; a RESET
        under way stops (faults win over everything)."""
        self.fault_latched = True
        self.latched_current = 0.0
        self._resetting_until = None

    def wait_fds(self) -> tuple[int, ...]:
        """File descriptors the serving loop should wake on besides the pty: none, this runs in-process."""
        return ()

    def close(self) -> None:
        """Nothing to release: the plant lives in this process."""

    def _respond(self, frame: Frame, now: float) -> HelloAck | State | Nack:
        if is_reply(frame.type) or frame.type not in MESSAGE_CLASSES:
            return Nack(NackCode.UNKNOWN_TYPE, frame.type)
        try:
            message = decode(frame)
        except RigProtocolError:
            return Nack(NackCode.BAD_LENGTH, frame.type)
        if isinstance(message, Hello):
            self.watchdog_tripped = False  # a new session starts without the last one's trip
            return self._hello_ack()
        if isinstance(message, Command):
            return self._command(message.current, now)
        if isinstance(message, Reset):
            if not (self.estop_latched or self.fault_latched):
                self._start_reset(now)
        elif isinstance(message, EStop):
            self.estops += 1
            self.estop_latched = True
            self.latched_current = 0.0
            self._watchdog_from = None
            self._resetting_until = None  # an e-stop aborts a RESET under way
        elif isinstance(message, Clear):
            self.estop_latched = self.fault_latched = self.watchdog_tripped = False
        elif not isinstance(message, Ping):
            return Nack(NackCode.UNKNOWN_TYPE, frame.type)
        return self._state()

    def _hello_ack(self) -> HelloAck:
        settings = self.settings
        capabilities = Capability.RESET | (Capability.LOCKSTEP if settings.lockstep else Capability.NONE)
        return HelloAck(
            version=settings.protocol_version,
            capabilities=capabilities,
            watchdog_ms=round(settings.watchdog_s * 1000),
            max_current=settings.max_current,
            control_rate_hz=1.0 / settings.setup.model.dt,
            firmware_id=settings.firmware_id,
        )

    def _command(self, requested: float, now: float) -> State | Nack:
        if not math.isfinite(requested):
            self.latched_current = 0.0
            return Nack(NackCode.BAD_VALUE, MessageType.COMMAND)
        if self._resetting_until is not None:
            return Nack(NackCode.BUSY, MessageType.COMMAND)
        self.commands += 1
        self.largest_command = max(self.largest_command, abs(requested))
        limit = self.settings.max_current
        clamped = abs(requested) > limit
        if not (self.estop_latched or self.fault_latched):
            self.latched_current = math.copysign(limit, requested) if clamped else requested
            self._watchdog_from = now
        if self.settings.lockstep:
            steps = self.plant.setup.substeps
            self.plant.advance(self.latched_current, steps)
            self._substeps += steps
            self._last_reading = self.plant.measure()
        return self._state(StateFlag.CLAMPED if clamped else StateFlag.NONE)

    def _start_reset(self, now: float) -> None:
        self.latched_current = 0.0
        self._watchdog_from = None
        self.watchdog_tripped = False
        if self.settings.lockstep or self.settings.reset_seconds <= 0:
            self._restart_plant()
        else:
            self._resetting_until = now + self.settings.reset_seconds

    def _restart_plant(self) -> None:
        self.plant.reset(self._noise(self.resets))
        self.resets += 1
        self._resetting_until = None
        self._frozen = None
        self._last_reading = self.plant.measure()

    def _state(self, extra: StateFlag = StateFlag.NONE) -> State:
        angle, velocity = self._frozen or self._reading()
        flags = extra
        for active, flag in (
            (self.watchdog_tripped, StateFlag.WATCHDOG_TRIPPED),
            (self.estop_latched, StateFlag.ESTOP_LATCHED),
            (self.fault_latched, StateFlag.FAULT),
            (self._resetting_until is not None, StateFlag.RESETTING),
        ):
            if active:
                flags |= flag
        timestamp_us = round(self._substeps * self.substep_s * 1e6) % TIMESTAMP_MODULUS
        return State(angle, velocity, self.plant.current, timestamp_us, flags)

    def _reading(self) -> tuple[float, float]:
        """Real time samples the plant now; lockstep repeats the measurement taken at the last step."""
        if not self.settings.lockstep:
            self._last_reading = self.plant.measure()
        return self._last_reading

    def _substep_at(self, moment: float) -> int:
        return math.floor((moment - self._origin) / self.substep_s)

    def _run_to(self, substep: int) -> None:
        due = substep - self._substeps
        if due > 0:
            self.plant.advance(self.latched_current, due)
            self._substeps = substep

    def _noise(self, episode: int) -> np.random.Generator | SplitMixNormal:
        if self.settings.plant == "euler":
            return SplitMixNormal(self.settings.seed, episode)
        return np.random.default_rng(episode_noise_seed(self.settings.seed, episode))
