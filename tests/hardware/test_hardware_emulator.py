"""The emulator: its plant, its clocks, its configuration and CLI, and random bytes over its pty."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial
import tyro
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware import Emulator, EmulatorConfig, FaultSpec, PendulumRig
from hardware.faults import FaultInjector
from hardware.firmware import EmulatedFirmware
from hardware.parser import FrameParser
from hardware.protocol import Command, Ping, StateFlag, decode, encode
from sims.reality.pendulum import EpisodeSetup
from sims.reality.pendulum_plant import PendulumPlant

pytestmark = pytest.mark.timeout(60)
REPO = Path(__file__).resolve().parents[2]


def test_the_plant_advanced_in_pieces_is_the_plant_stepped_whole():
    setup = EpisodeSetup.at_gap(1.0)
    whole = PendulumPlant(setup, np.random.default_rng(0))
    pieces = PendulumPlant(setup, np.random.default_rng(0))
    for command in (0.0, 0.7, -0.4, 1.0):
        whole.step(command)
        pieces.advance(command, 3)
        pieces.advance(command, setup.substeps - 3)
        assert whole.measure() == pieces.measure()
    assert whole.current == pieces.current != 0.0
    pieces.reset(np.random.default_rng(0))
    assert pieces.measure() == PendulumPlant(setup, np.random.default_rng(0)).measure()


def test_the_device_clock_follows_the_wall_clock_in_real_time_and_the_commands_in_lockstep(rig_device):
    """Both firmwares (tests/hardware/conftest.py): the Python one and the compiled C one behind the relay."""
    with (
        rig_device() as emulator,
        PendulumRig(emulator.path, reply_timeout=0.25, attempts=5) as rig,
    ):
        sent = time.monotonic()
        first = rig.ping().timestamp_us
        answered = time.monotonic()
        time.sleep(0.2)
        sent_again = time.monotonic()
        elapsed_us = rig.ping().timestamp_us - first
        answered_again = time.monotonic()
        # Each sample lies between its request and its reply; the device clock counts 1 ms substeps.
        assert (sent_again - answered) * 1e6 - 1000 <= elapsed_us <= (answered_again - sent) * 1e6 + 1000
    with (
        rig_device(lockstep=True) as emulator,
        PendulumRig(emulator.path, reply_timeout=0.25, attempts=5) as rig,
    ):
        first = rig.ping().timestamp_us
        time.sleep(0.05)
        assert rig.ping().timestamp_us == first  # silence freezes the plant
        rig.command(0.0)
        assert rig.ping().timestamp_us - first == 10_000  # one control step per COMMAND


def test_the_watchdog_trips_100_ms_after_the_last_command_at_that_substep():
    # At gap 0 the motor current is the latched current: no lag, no latency.
    firmware = EmulatedFirmware(EmulatorConfig(gap=0.0).firmware_settings(), now=0.0)
    firmware.receive(encode(Command(0.8), 1), now=0.0)
    firmware.receive(encode(Command(0.8), 2), now=0.06)  # fed again
    firmware.advance_to(0.159)
    assert not firmware.watchdog_tripped and firmware.plant.current == 0.8
    firmware.advance_to(0.200)
    assert firmware.watchdog_tripped and firmware.latched_current == 0.0 and firmware.plant.current == 0.0
    reference = PendulumPlant(EpisodeSetup.at_gap(0.0), np.random.default_rng(0))
    reference.advance(0.8, 160)  # driven until 100 ms after the last COMMAND, then unpowered
    reference.advance(0.0, 40)
    assert firmware.plant.body.angle == reference.body.angle
    (reply,) = firmware.receive(encode(Ping(), 3), now=0.2)
    assert decode(FrameParser().feed(reply)[0]).flags == StateFlag.WATCHDOG_TRIPPED
    lockstep = EmulatedFirmware(EmulatorConfig(lockstep=True).firmware_settings(), now=0.0)
    lockstep.receive(encode(Command(0.8), 1), now=0.0)
    lockstep.advance_to(100.0)
    assert not lockstep.watchdog_tripped and lockstep.latched_current == 0.8  # silence freezes it instead


def test_fault_specs_parse_and_bad_ones_are_explained():
    assert FaultSpec.parse("delay:p=0.25,seconds=0.05") == FaultSpec("delay", 0.25, None, 0.05)
    assert FaultSpec.parse("disconnect:after=300").duration_s == 1.0
    for text, message in [
        ("teleport:p=0.1", "unknown fault kind 'teleport'; valid kinds: drop, corrupt"),
        ("drop", "give p=PROBABILITY"),
        ("drop:p=2", r"p must be in \[0, 1\], got 2.0"),
        ("drop:after=0", "after must be an integer >= 1, got 0"),
        ("drop:p=0.1,seconds=1", "fault drop takes no seconds"),
        ("delay:p=x", "p must be a number, got 'x'"),
        ("delay:q=1", "expected p=..., after=... or seconds=..., got 'q=1'"),
    ]:
        with pytest.raises(ValueError, match=message):
            FaultSpec.parse(text)


def test_faults_fire_reproducibly_from_the_seed():
    specs = [FaultSpec("drop", 0.3), FaultSpec("corrupt", 0.2), FaultSpec("stuck", after=5)]

    def history(seed: int) -> list[list[str]]:
        injector = FaultInjector(specs, seed)
        return [sorted(injector.faults_for_next_reply()) for _ in range(50)]

    assert history(1) == history(1) != history(2)
    assert history(1)[4].count("stuck") == 1 and sum(kinds.count("stuck") for kinds in history(1)) == 1
    injector = FaultInjector(specs, 0)
    frame = encode(Ping(), 1)
    assert injector.corrupt(frame) != frame and len(injector.corrupt(frame)) == len(frame)
    assert 1 <= len(injector.garbage()) <= 16


def test_the_emulator_will_not_replace_a_file_with_its_link(tmp_path):
    precious = tmp_path / "notes.txt"
    precious.write_text("keep me")
    with pytest.raises(ValueError, match="exists and is not a symlink"):
        Emulator(EmulatorConfig(link=str(precious)))
    assert precious.read_text() == "keep me"


def test_the_config_validates_and_tyro_builds_it_from_flags():
    config = tyro.cli(
        EmulatorConfig, args=["--lockstep", "--gap", "0.5", "--faults", "drop:p=0.1", "stuck:after=9"]
    )
    assert config.lockstep and config.gap == 0.5
    assert config.fault_specs() == (FaultSpec("drop", 0.1), FaultSpec("stuck", after=9))
    with pytest.raises(ValueError, match=r"gap must be a number in \[0.0, 2.0\], got 3"):
        EmulatorConfig(gap=3)
    with pytest.raises(ValueError, match="max_current must be > 0 A"):
        EmulatorConfig(max_current=0)
    with pytest.raises(ValueError, match="firmware_id must be at most 32 bytes"):
        EmulatorConfig(firmware_id="x" * 33)
    with pytest.raises(ValueError, match="unknown fault kind"):
        EmulatorConfig(faults=("boom:p=1",))
    with pytest.raises(ValueError, match="plant must be one of pymunk, euler, got 'ode'"):
        EmulatorConfig(plant="ode")
    with pytest.raises(ValueError, match="simulates the euler plant only, got plant 'pymunk'"):
        EmulatorConfig(firmware_binary="firmware/build/host/rig-firmware")
    with pytest.raises(ValueError, match=r"substeps dividing 10000, got dt 0\.01 and 3 substeps"):
        EmulatorConfig(plant="euler", substeps=3)
    with pytest.raises(ValueError, match="'/no/such/firmware' is not an executable file; build it with make"):
        Emulator(EmulatorConfig(plant="euler", firmware_binary="/no/such/firmware"))


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM])
def test_the_cli_prints_the_device_path_and_serves_until_stopped(stop_signal):
    code = "import sys; from hardware.emulator import *; sys.exit(run(EmulatorConfig(lockstep=True)))"
    process = subprocess.Popen(
        [sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        path = process.stdout.readline().strip()
        assert path.startswith("/dev/pts/")
        with PendulumRig(path, reply_timeout=0.25, attempts=5) as rig:
            assert rig.lockstep and rig.hello.firmware_id == "ges-drs emulator"
        process.send_signal(stop_signal)
        assert process.wait(timeout=5) == 0
        assert "lockstep pendulum rig" in process.stderr.read()
    finally:
        process.kill()
        process.wait()


@pytest.fixture(scope="module")
def served_pty():
    emulator = Emulator(EmulatorConfig(lockstep=True)).start()
    port = serial.serial_for_url(emulator.path, timeout=0.05)
    yield emulator, port
    port.close()
    emulator.stop()


@settings(max_examples=40, deadline=None)
@given(st.binary(max_size=300), st.integers(min_value=0, max_value=255))
def test_random_bytes_over_the_pty_never_stop_the_emulator(served_pty, data, seq):
    emulator, port = served_pty
    port.write(data)
    # Enough bytes to complete any half-received frame, then a PING: its answer must come back.
    port.write(b"\xaa" * 70 + encode(Ping(), seq))
    parser, deadline = FrameParser(), time.monotonic() + 2.0
    answered = False
    while not answered and time.monotonic() < deadline:
        answered = any(frame.seq == seq for frame in parser.feed(port.read(max(1, port.in_waiting))))
    assert answered and emulator.error is None and emulator.serving
    port.reset_input_buffer()
