"""A run directory: ``config.json`` (the settings it started with), ``log.jsonl`` (one JSON object per
iteration, appended, flushed and fsynced) and ``checkpoint.npz`` (everything resume needs, replaced
atomically). A process killed at any moment leaves both files valid: at worst the log holds one row past
the checkpoint, or half a row, and ``RunDirectory.open`` cuts the log back to the checkpoint."""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

CONFIG_FILE = "config.json"
LOG_FILE = "log.jsonl"
CHECKPOINT_FILE = "checkpoint.npz"


class RunError(Exception):
    """A run directory that cannot be created or resumed; the message says why."""


def json_safe(value: object) -> object:
    """JSON has no NaN or infinity: they become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class RunDirectory:
    def __init__(self, path: Path):
        self.path = Path(path)

    @property
    def log_path(self) -> Path:
        return self.path / LOG_FILE

    @property
    def checkpoint_path(self) -> Path:
        return self.path / CHECKPOINT_FILE

    @classmethod
    def create(cls, path: Path, config_json: str) -> RunDirectory:
        path = Path(path)
        if (path / CONFIG_FILE).exists():
            raise RunError(
                f"{path} already holds a run; resume it with --resume {path} or choose another --out"
            )
        path.mkdir(parents=True, exist_ok=True)
        run = cls(path)
        _write_atomically(path / CONFIG_FILE, config_json.encode())
        run.log_path.touch()
        return run

    @classmethod
    def open(cls, path: Path) -> tuple[RunDirectory, dict[str, np.ndarray] | None]:
        """An existing run and its checkpoint (None before the first iteration finished); the log is cut
        back to the checkpoint's iteration. ``RunError`` if it is not a run or the checkpoint is corrupted."""
        path = Path(path)
        if not (path / CONFIG_FILE).is_file():
            raise RunError(f"{path} is not a run directory (no {CONFIG_FILE})")
        run = cls(path)
        checkpoint = run.read_checkpoint()
        done = int(checkpoint["trainer.iteration"]) if checkpoint is not None else 0
        run.truncate_log(done)
        return run, checkpoint

    def read_config(self) -> str:
        return (self.path / CONFIG_FILE).read_text()

    def read_checkpoint(self) -> dict[str, np.ndarray] | None:
        if not self.checkpoint_path.exists():
            return None
        try:
            with np.load(self.checkpoint_path, allow_pickle=False) as archive:
                arrays = {name: archive[name] for name in archive.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
            raise RunError(f"checkpoint {self.checkpoint_path} is corrupted: {error}") from error
        if "trainer.iteration" not in arrays:
            raise RunError(f"checkpoint {self.checkpoint_path} is corrupted: it has no trainer.iteration")
        return arrays

    def read_log(self) -> list[dict]:
        """The complete rows of the log (a half-written last line is left out)."""
        rows = []
        for line in self.log_path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                break
        return rows

    def truncate_log(self, iterations_done: int) -> None:
        """Keep exactly the rows of iterations ``0 .. iterations_done - 1``."""
        rows = [row for row in self.read_log() if row.get("iteration", math.inf) < iterations_done]
        if len(rows) != iterations_done:
            raise RunError(
                f"{self.log_path} has {len(rows)} complete rows before iteration {iterations_done}, "
                f"the checkpoint says {iterations_done} iterations are done"
            )
        text = "".join(json.dumps(row) + "\n" for row in rows)
        if self.log_path.read_text() != text:
            _write_atomically(self.log_path, text.encode())

    def append(self, record: Mapping[str, object]) -> None:
        line = json.dumps({key: json_safe(value) for key, value in record.items()}) + "\n"
        with open(self.log_path, "a") as log:
            log.write(line)
            log.flush()
            os.fsync(log.fileno())

    def write_checkpoint(self, arrays: Mapping[str, np.ndarray]) -> None:
        temporary = self.checkpoint_path.with_suffix(".tmp.npz")
        with open(temporary, "wb") as file:
            np.savez(file, **arrays)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, self.checkpoint_path)


def _write_atomically(path: Path, data: bytes) -> None:
    temporary = path.with_name(path.name + ".tmp")
    with open(temporary, "wb") as file:
        file.write(data)
        file.flush()
        os.fsync(file.fileno())
    os.replace(temporary, path)
