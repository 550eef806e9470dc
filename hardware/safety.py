"""Stop the motor when the program stops: at interpreter exit and on Ctrl-C.

The stop callback must be quick and must not take locks: on SIGINT it runs in the main thread between
two bytecodes, possibly in the middle of the driver's own request.
"""

from __future__ import annotations

import atexit
import os
import signal
import threading
from collections.abc import Callable
from types import FrameType


class StopHooks:
    """Calls ``stop`` at interpreter exit and on SIGINT, then hands SIGINT on to the previous handler.

    The SIGINT handler is installed only from the main thread (Python allows no other) and only when
    ``handle_sigint`` is true; ``remove`` restores the previous handler unless another was installed since.
    """

    def __init__(self, stop: Callable[[], object], *, handle_sigint: bool = True):
        self._stop = stop
        self._previous_sigint: signal.Handlers | Callable | int | None = None
        self._sigint_installed = False
        atexit.register(self._stop)
        if handle_sigint and threading.current_thread() is threading.main_thread():
            self._previous_sigint = signal.getsignal(signal.SIGINT)
            signal.signal(signal.SIGINT, self._on_sigint)
            self._sigint_installed = True

    def remove(self) -> None:
        atexit.unregister(self._stop)
        if self._sigint_installed and threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGINT) == self._on_sigint:
                signal.signal(signal.SIGINT, self._previous_sigint)
            self._sigint_installed = False

    def _on_sigint(self, signum: int, frame: FrameType | None) -> None:
        self._stop()
        previous = self._previous_sigint
        if callable(previous):
            previous(signum, frame)
        elif previous == signal.SIG_DFL:
            # The default action ends the process: restore it and deliver the signal again.
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGINT)
        # SIG_IGN, or a handler not installed from Python (None): nothing more to do.
