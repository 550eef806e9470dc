"""A thread-safe, versioned training configuration: GUI callbacks and the CLI write it, the trainer
reads one snapshot at the start of each iteration, so a change applies from the next iteration on."""

from __future__ import annotations

import threading
from typing import Any

from app.config import TrainConfig


class LiveConfig:
    def __init__(self, config: TrainConfig):
        self._lock = threading.Lock()
        self._config = config
        self._version = 0

    def snapshot(self) -> tuple[TrainConfig, int]:
        with self._lock:
            return self._config, self._version

    def update(self, **changes: Any) -> tuple[TrainConfig, int]:
        """Apply ``changes`` (validated as a whole); ``ConfigError`` leaves the configuration as it was."""
        with self._lock:
            updated = self._config.replace(**changes)
            if updated != self._config:
                self._config = updated
                self._version += 1
            return self._config, self._version

    def reset(self, config: TrainConfig, version: int) -> None:
        """Adopt a configuration restored from a checkpoint."""
        with self._lock:
            self._config, self._version = config, version
