"""Classroom mode: who may change anything.

Bound to 127.0.0.1 (the default) every client is the presenter. With ``--share-lan`` the server binds
0.0.0.0 and prints a presenter token; a client may change settings only after entering it, and every
control callback asks ``may_change`` for the client that sent the change, so a change from any other
client is rejected on the server even if its browser was tampered with to enable the controls.
"""

from __future__ import annotations

import secrets
import threading
import time

# No 0/O, 1/l/I: the token is read off a projector and typed by hand.
TOKEN_ALPHABET = "abcdefghjkmnpqrstuvwxyz23456789"
TOKEN_LENGTH = 8  # 31^8 ≈ 8.5e11 tokens
RETRY_DELAY_S = 1.0  # after a wrong token, that client waits this long before the next try counts


class PresenterGate:
    """``PresenterGate(token=None)`` lets everyone change; ``PresenterGate.with_new_token()`` does not."""

    def __init__(self, token: str | None = None, *, retry_delay_s: float = RETRY_DELAY_S):
        self.token = token
        self.retry_delay_s = retry_delay_s
        self._lock = threading.Lock()
        self._presenters: set[int] = set()
        self._next_try: dict[int, float] = {}

    @classmethod
    def with_new_token(cls) -> PresenterGate:
        return cls("".join(secrets.choice(TOKEN_ALPHABET) for _ in range(TOKEN_LENGTH)))

    @property
    def open(self) -> bool:
        """True when no token is needed (the server is reachable from this computer only)."""
        return self.token is None

    def may_change(self, client_id: int | None) -> bool:
        if self.token is None:
            return True
        with self._lock:
            return client_id in self._presenters

    def unlock(self, client_id: int, attempt: str) -> str | None:
        """Make ``client_id`` a presenter if ``attempt`` is the token; otherwise the reason it is not."""
        if self.token is None:
            return None
        now = time.monotonic()
        with self._lock:
            if now < self._next_try.get(client_id, 0.0):
                return "too fast: wait a second before trying again"
            if secrets.compare_digest(attempt.strip().lower().encode(), self.token.encode()):
                self._presenters.add(client_id)
                self._next_try.pop(client_id, None)
                return None
            self._next_try[client_id] = now + self.retry_delay_s
            return "wrong presenter token"

    def forget(self, client_id: int) -> None:
        """A client disconnected: a new connection starts read-only again."""
        with self._lock:
            self._presenters.discard(client_id)
            self._next_try.pop(client_id, None)
