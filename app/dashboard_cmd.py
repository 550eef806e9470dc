"""``ges-drs dashboard``: serve the live training dashboard and print its address.

Training starts at once on the dashboard's defaults (the pendulum, Guided-ES, the reality model), with no
hardware and no network. The server binds 127.0.0.1 unless ``--share-lan`` (classroom mode) binds every
interface and prints the presenter token, a presenter link that unlocks a browser without typing it, and
every LAN address a student can type, with the first one's QR code.
"""

from __future__ import annotations

import ipaddress
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from app.errors import ConfigError
from app.limits import REPLAY_SPEED
from app.network import BindError, check_bindable
from app.paths import require_creatable_directory

EVERY_INTERFACE = "0.0.0.0"


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class DashboardCommand:
    """Serve the live training dashboard in the browser."""

    host: str = "127.0.0.1"
    """Address to bind: a loopback address, or with --share-lan any (127.0.0.1 then means 0.0.0.0)."""
    port: int = 8080
    """Port to serve on (viser takes the next free one if it is in use; the printed address says which)."""
    share_lan: bool = False
    """Classroom mode: serve the LAN and print a presenter token; clients without it are read-only."""
    autostart: bool = True
    """Start training at once (--no-autostart: wait for Start or Step)."""
    runs_dir: Path = Path("runs")
    """Every run the dashboard starts writes a trainer run directory here."""
    replay_speed: float = 1.0
    """Replay speed at start, in [0, 4]; 0 freezes the scene (a browser without a GPU then rests)."""

    def __post_init__(self) -> None:
        if isinstance(self.port, bool) or not 1 <= self.port <= 65535:
            raise ConfigError(f"--port = {self.port!r} is invalid: must be an integer in [1, 65535]")
        try:
            REPLAY_SPEED.check("--replay-speed", self.replay_speed)
        except ValueError as error:
            raise ConfigError(f"{error} (0 freezes the scene, 1 is real time)") from None
        if not self.share_lan and not _is_loopback(self.host):
            raise ConfigError(
                f"--host = {self.host!r} would serve the network without a presenter token: "
                "use --share-lan for classroom mode, or a loopback address"
            )

    @property
    def bind_host(self) -> str:
        return EVERY_INTERFACE if self.share_lan and _is_loopback(self.host) else self.host


def run(command: DashboardCommand) -> int:
    # Imported here: JAX and viser take seconds to load, which `ges-drs --help` must not pay.
    try:
        require_creatable_directory("--runs-dir", command.runs_dir)
        check_bindable(command.bind_host, command.port)  # before JAX loads: a bad --host fails at once
        command.runs_dir.mkdir(parents=True, exist_ok=True)
    except (ConfigError, BindError, OSError) as error:
        print(f"ges-drs dashboard: {error}", file=sys.stderr)
        return 2
    from app.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # before anything compiles: a second start reads its programs from disk
    from app.dashboard.choices import DASHBOARD_DEFAULTS
    from app.dashboard.gate import PresenterGate
    from app.dashboard.session import TrainingSession

    gate = PresenterGate.with_new_token() if command.share_lan else PresenterGate()
    session = TrainingSession(DASHBOARD_DEFAULTS, command.runs_dir, autostart=command.autostart)
    # Warm-up while the page loads: the first run builds its trainer and compiles (or loads from the
    # cache) its first iteration while viser, the scene and the plots load and the browser opens the page.
    session.start_thread()
    from app.dashboard.server import Dashboard

    dashboard = Dashboard(
        session,
        host=command.bind_host,
        port=command.port,
        gate=gate,
        session_started=True,
        replay_speed=command.replay_speed,
    )
    stopping = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stopping.set())
    try:
        dashboard.start()
    except BindError as error:
        session.stop()
        print(f"ges-drs dashboard: {error}", file=sys.stderr)
        return 2
    try:
        print(dashboard.url, flush=True)
        if dashboard.port != command.port:
            print(
                f"ges-drs dashboard: port {command.port} is in use; serving on {dashboard.port}",
                file=sys.stderr,
            )
        if command.share_lan:
            print_classroom(dashboard, gate)
        print(f"runs are written under {command.runs_dir}; Ctrl-C stops", file=sys.stderr, flush=True)
        while not stopping.wait(1.0):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        dashboard.stop()
    return 0


def print_classroom(dashboard, gate) -> None:
    """Classroom mode's lines: the token, the presenter link, every address a student can type, and the
    QR code of the first (see docs/classroom.md)."""
    from app.dashboard import qr
    from app.dashboard.presenter_link import presenter_url

    print(f"presenter token: {gate.token}", flush=True)
    print(
        f"presenter link (unlocks that browser, stays unlocked across reloads): "
        f"{presenter_url(dashboard.url, gate.token)}",
        flush=True,
    )
    urls = dashboard.classroom.student_urls
    if urls:
        print(f"presenter link on another device: {presenter_url(urls[0], gate.token)}", flush=True)
    if not urls:
        print(
            "students: no LAN address found on this computer's interfaces; join the classroom's network "
            "and restart (the page then shows the address and its QR code)",
            flush=True,
        )
        return
    for url in urls:
        print(f"students open {url} (read-only)", flush=True)
    print(qr.terminal_text(urls[0], ansi=sys.stdout.isatty()), flush=True)
