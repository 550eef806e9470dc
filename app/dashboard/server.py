"""The dashboard's web server: a ``viser.ViserServer`` with the shared scene and learning panel, a control
panel per client, and the threads that keep them in step with the training session.

Threads (all daemons, all stopped by ``stop``): viser's server thread and callback pool; the session's
training thread; the replay rollout worker; the scene's replay loop; and the refresher here, which
updates the status line, stats, events and plots, and re-syncs every client's controls when the
session's configuration changes (at once after a control change, else every ``REFRESH_S`` seconds).

Nothing reaches the network: viser's share-URL tunnel, which a client can request with one message, is
unregistered, and its button hidden. No other page can drive it: every request must be addressed to the
dashboard's own host names and come from its own origin (``app.dashboard.origin``).
"""

from __future__ import annotations

import threading
import time

import viser
from viser import _messages

from app.dashboard.broadcast import share_windows
from app.dashboard.choices import environment_label
from app.dashboard.classroom import Classroom
from app.dashboard.controls import ControlPanel
from app.dashboard.gate import PresenterGate
from app.dashboard.lesson import LessonProgress
from app.dashboard.origin import LOOPBACK_NAMES, client_address, start_guarded_server
from app.dashboard.plane_panel import SearchPlanePanel
from app.dashboard.plots import LearningPanel, escape_markdown
from app.dashboard.presenter_link import PresenterLinkGuard, presenter_cookie
from app.dashboard.rollouts import ReplayWorker
from app.dashboard.runs import loadable_runs
from app.dashboard.scene import SceneView
from app.dashboard.session import TrainingSession
from app.dashboard.state import Snapshot
from app.network import check_bindable, lan_addresses

REFRESH_S = 0.5
MIN_REFRESH_S = 0.1  # the refresher redraws after each iteration, but at most this often
RESTORE_NUMBERS_S = 3.0  # how often a presenter's number boxes are sent their values (see restore_numbers)
STATE_BADGES = {
    "starting": "Compiling…",
    "training": "Training",
    "paused": "Paused",
    "finished": "Budget reached",
    "error": "Error",
}


def status_markdown(snapshot: Snapshot) -> str:
    status = snapshot.status
    badge = STATE_BADGES.get(status.state, status.state)
    if snapshot.racing:
        badge += " (race)"
    return f"**{badge}** · {escape_markdown(status.message)}"


def served_hosts(host: str) -> list[str]:
    """The names a page of the dashboard bound to ``host`` may be addressed by (see ``origin``)."""
    if host in ("0.0.0.0", "::"):
        return [*LOOPBACK_NAMES, *lan_addresses()]
    if host in LOOPBACK_NAMES or host.startswith("127."):
        return [host, *LOOPBACK_NAMES]
    return [host]


class Dashboard:
    """Serves ``session`` on ``host:port``; ``gate`` decides who may change it (default: everyone)."""

    def __init__(
        self,
        session: TrainingSession,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        gate: PresenterGate | None = None,
        session_started: bool = False,
        replay_speed: float = 1.0,
    ):
        """``session_started``: the caller already started the session's thread (to warm it up while
        viser loads, see ``app.dashboard_cmd``); otherwise ``start`` starts it. ``replay_speed``: the
        replay slider's value at start (0 freezes the scene)."""
        self.replay_speed = replay_speed
        self.session, self.host, self.requested_port = session, host, port
        self.session_started = session_started
        self.allowed_hosts = served_hosts(host)
        self.gate = gate or PresenterGate()
        self.lesson = LessonProgress()  # one class sequence for every page
        self._classroom: Classroom | None = None
        self.panels: dict[int, ControlPanel] = {}
        self._skipped_runs: set[str] = set()
        self._panels_lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._refresher = threading.Thread(target=self._refresh_loop, name="dashboard-refresher", daemon=True)

    def start(self) -> None:
        """Serve; ``BindError`` (before anything starts) when the address cannot be served on."""
        check_bindable(self.host, self.requested_port)
        self.server = start_guarded_server(
            PresenterLinkGuard(self.allowed_hosts, self.gate),
            host=self.host,
            port=self.requested_port,
            label="ges-drs",
            verbose=False,
        )
        share_windows(self.server)  # one encoding per window for all viewers, paced (app.dashboard.broadcast)
        # A client's ShareUrlRequest would open a tunnel through viser's share server: not in a classroom.
        self.server._websock_server.unregister_handler(_messages.ShareUrlRequest)
        self.server.gui.configure_theme(show_share_button=False, control_width="medium")
        self.status = self.server.gui.add_markdown("", order=1)
        self.learning = LearningPanel(self.server, self.gate)
        self.plane = SearchPlanePanel(self.server, self.learning.panel)
        self.replays = ReplayWorker(self.session)
        self.scene = SceneView(self.server, self.session, self.replays)
        self.scene.speed = self.replay_speed
        self.server.on_client_connect(self._connected)
        self.server.on_client_disconnect(self._disconnected)
        if not self.session_started:
            self.session.start_thread()
            self.session_started = True
        self.replays.start()
        self.scene.start()
        self._refresher.start()

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        """The address to open on this computer (0.0.0.0 is no address to open)."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}"

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._refresher.is_alive():
            self._refresher.join(5.0)
        self.scene.stop()
        self.replays.stop()
        self.session.stop()
        with self._panels_lock:
            for panel in self.panels.values():
                panel.close()
            self.panels.clear()
        self.server.stop()

    def client_count(self) -> int:
        with self._panels_lock:
            return len(self.panels)

    @property
    def classroom(self) -> Classroom:
        """The students' addresses the page shows (none unless serving the LAN); read once, at start."""
        if self._classroom is None:
            shared = self.host in ("0.0.0.0", "::")
            self._classroom = Classroom.for_lan(lan_addresses(), self.port) if shared else Classroom()
        return self._classroom

    def _connected(self, client: viser.ClientHandle) -> None:
        # A browser that opened the presenter link (now or before a reload) carries the presenter cookie.
        self.gate.admit(client.client_id, presenter_cookie(self.server, client.client_id, self.port))
        panel = ControlPanel(
            client,
            self.session,
            self.gate,
            scene=self.scene,
            on_change=self._poke,
            address=client_address(self.server, client.client_id),
            lesson=self.lesson,
            classroom=self.classroom,
        )
        panel.show_runs(self._list_runs())
        self.scene.follow_aspect(client)
        with self._panels_lock:
            self.panels[client.client_id] = panel

    def _disconnected(self, client: viser.ClientHandle) -> None:
        with self._panels_lock:
            panel = self.panels.pop(client.client_id, None)
        if panel is not None:
            panel.close()
        self.gate.forget(client.client_id)
        self.scene.forget(client)

    def _list_runs(self) -> list[str]:
        """The loadable runs; runs whose names cannot be listed are named once in the events."""
        names, skipped = loadable_runs(self.session.runs_dir)
        new = sorted(set(skipped) - self._skipped_runs)
        if new:
            self._skipped_runs.update(new)
            self.session.note(f"runs not listed for Load (their names are not plain ASCII): {', '.join(new)}")
        return names

    def _poke(self) -> None:
        """A control changed: refresh now (the panels re-sync even if the session refused the change)."""
        self._wake.set()
        self.session.wake()

    def _refresh_loop(self) -> None:
        """After every change of the session (an iteration, an event), at most every ``MIN_REFRESH_S``:
        the status line, the learning and plane panels; each client's controls when the configuration
        may have changed, at most every ``REFRESH_S`` unless a control was touched."""
        seen = synced_revision = -1
        synced_at = -REFRESH_S
        shown_status = ""
        restored_at = time.monotonic()
        while not self._stop.is_set():
            self.session.wait_for_change(seen, REFRESH_S, self._wake.is_set)
            started = time.monotonic()
            woken = self._wake.is_set()
            self._wake.clear()
            snapshot = self.session.snapshot()
            seen = snapshot.revision
            status = status_markdown(snapshot)
            if status != shown_status:
                self.status.content = shown_status = status
            self.learning.refresh(snapshot, environment_label(snapshot.config))
            self.plane.refresh(snapshot)
            if woken or (snapshot.revision != synced_revision and started - synced_at >= REFRESH_S):
                self._sync_panels(snapshot, list_runs=snapshot.revision != synced_revision)
                synced_revision, synced_at = snapshot.revision, started
            if started - restored_at > RESTORE_NUMBERS_S:
                restored_at = started
                with self._panels_lock:
                    panels = list(self.panels.values())
                for panel in panels:
                    panel.restore_numbers()
            self._stop.wait(max(0.0, MIN_REFRESH_S - (time.monotonic() - started)))

    def _sync_panels(self, snapshot: Snapshot, *, list_runs: bool) -> None:
        names = self._list_runs() if list_runs else None
        with self._panels_lock:
            panels = list(self.panels.values())
        for panel in panels:
            panel.sync(snapshot.config)
            panel.show_rig(snapshot.rig)
            if names is not None:
                panel.show_runs(names)
