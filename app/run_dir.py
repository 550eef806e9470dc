"""A run directory: ``config.json`` (the settings it started with), ``log.jsonl`` (one JSON object per
iteration, appended, flushed and fsynced) and ``checkpoint.npz`` (everything resume needs, replaced
atomically). A process killed at any moment leaves both files valid: at worst the log holds one row past
the checkpoint, or half a row, which resuming cuts back to the checkpoint.

Resuming first checks the whole directory and changes nothing until every check has passed
(``RunDirectory.open`` only reads; ``commit_resume`` then cuts the log and removes a stale temporary
file), so a damaged directory is refused with one line naming the file and the problem and is left
exactly as it was. A log with rows but no checkpoint is refused too: starting it again at iteration 0
would overwrite what it holds.

A write that fails (a full disk, above all) leaves the last checkpoint and the log as they were before the
iteration: the temporary checkpoint is removed and the log is cut back to its length before the append.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import numbers
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

CONFIG_FILE = "config.json"
LOG_FILE = "log.jsonl"
CHECKPOINT_FILE = "checkpoint.npz"
TEMPORARY_CHECKPOINT = "checkpoint.tmp.npz"
ROW_INTEGERS = ("iteration", "episodes", "sim_rollouts")


class RunError(Exception):
    """A run directory that cannot be created, resumed or written; the message says why."""


class RunWriteError(RunError):
    """Writing the log or the checkpoint failed; the run's files are as they were before the iteration."""


def json_safe(value: object) -> object:
    """JSON has no NaN or infinity: they become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _describe_os_error(error: OSError) -> str:
    if error.errno == errno.ENOSPC:
        return "no space left on the device"
    return error.strerror or str(error)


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
        try:
            path.mkdir(parents=True, exist_ok=True)
            run = cls(path)
            _write_atomically(path / CONFIG_FILE, config_json.encode())
            run.log_path.touch()
        except OSError as error:
            raise RunError(f"cannot create the run directory {path}: {_describe_os_error(error)}") from error
        return run

    @classmethod
    def open(cls, path: Path) -> tuple[RunDirectory, dict[str, np.ndarray] | None]:
        """An existing run and its checkpoint (None before the first iteration finished), after checking
        the config, every log row and the checkpoint's trainer fields; nothing is written. ``RunError``
        naming the file and the problem when something is damaged."""
        path = Path(path)
        if not path.is_dir():
            raise RunError(f"{path} is not a run directory (not a directory)")
        if not (path / CONFIG_FILE).is_file():
            raise RunError(f"{path} is not a run directory (no {CONFIG_FILE})")
        run = cls(path)
        run.read_config()
        rows = run.read_log(strict=True)
        checkpoint = run.read_checkpoint()
        if checkpoint is None and rows:
            raise RunError(
                f"{run.checkpoint_path} is missing but {run.log_path} holds {len(rows)} rows: refusing to "
                "start the run again from iteration 0 over them (move the log away to start afresh)"
            )
        done = checkpoint_iteration(checkpoint, run.checkpoint_path) if checkpoint is not None else 0
        before = [row for row in rows if row["iteration"] < done]
        if len(before) != done:
            raise RunError(
                f"{run.log_path} has {len(before)} complete rows before iteration {done}, "
                f"the checkpoint says {done} iterations are done"
            )
        return run, checkpoint

    def commit_resume(self, iterations_done: int) -> None:
        """After a resume's checks passed: cut the log back to the checkpoint, drop a stale temporary."""
        self.truncate_log(iterations_done)
        (self.path / TEMPORARY_CHECKPOINT).unlink(missing_ok=True)

    def read_config(self) -> str:
        path = self.path / CONFIG_FILE
        try:
            text = path.read_bytes().decode("utf-8")
            values = json.loads(text)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise RunError(f"{path} is unreadable: {error}") from error
        if not isinstance(values, dict):
            raise RunError(f"{path} is damaged: it holds a {type(values).__name__}, not a JSON object")
        return text

    def read_log(self, *, strict: bool = False) -> list[dict]:
        """The complete rows of the log (a half-written last line is left out). ``strict`` also checks
        each row (a JSON object whose iteration counts up from 0) and refuses a damaged line before the
        last, which a crash cannot leave."""
        try:
            lines = self.log_path.read_bytes().decode("utf-8").splitlines()
        except FileNotFoundError:
            if strict:
                raise RunError(f"{self.log_path} is missing") from None
            return []
        except (OSError, UnicodeDecodeError) as error:
            raise RunError(f"{self.log_path} is unreadable: {error}") from error
        rows = []
        for number, line in enumerate(lines, start=1):
            try:
                row = json.loads(line)
            except json.JSONDecodeError as error:
                if strict and number < len(lines):
                    raise RunError(f"{self.log_path} line {number} is not JSON: {error}") from error
                break
            if strict:
                _check_row(row, len(rows), f"{self.log_path} line {number}")
            rows.append(row)
        return rows

    def read_checkpoint(self) -> dict[str, np.ndarray] | None:
        if not self.checkpoint_path.exists():
            return None
        try:
            with np.load(self.checkpoint_path, allow_pickle=False) as archive:
                arrays = {name: archive[name] for name in archive.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
            raise RunError(f"checkpoint {self.checkpoint_path} is corrupted: {error}") from error
        checkpoint_iteration(arrays, self.checkpoint_path)
        return arrays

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
        """One row, written and fsynced; on failure the log is cut back to where it was."""
        line = (json.dumps({key: json_safe(value) for key, value in record.items()}) + "\n").encode()
        descriptor = os.open(self.log_path, os.O_WRONLY | os.O_APPEND)
        try:
            length = os.fstat(descriptor).st_size
            try:
                written = os.write(descriptor, line)
                if written != len(line):
                    raise OSError(errno.ENOSPC, f"wrote {written} of {len(line)} bytes")
                os.fsync(descriptor)
            except OSError as error:
                _cut_back(descriptor, length)
                raise RunWriteError(
                    f"cannot append to {self.log_path}: {_describe_os_error(error)}; the run is intact up to "
                    f"its last checkpoint: free space and resume with --resume {self.path}"
                ) from error
        finally:
            os.close(descriptor)

    def cut_log(self, length: int) -> None:
        """Cut the log back to ``length`` bytes in place (no new file: it must work on a full disk)."""
        with contextlib.suppress(OSError):
            os.truncate(self.log_path, length)

    def write_checkpoint(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Replace the checkpoint atomically; on failure the previous one stays and no temporary is left."""
        temporary = self.path / TEMPORARY_CHECKPOINT
        try:
            archive = io.BytesIO()  # built in memory, then one write: a third faster than savez to a file
            np.savez(archive, **arrays)
            with open(temporary, "wb") as file:
                file.write(archive.getbuffer())
                file.flush()
                os.fsync(file.fileno())
            os.replace(temporary, self.checkpoint_path)
        except OSError as error:
            temporary.unlink(missing_ok=True)
            raise RunWriteError(
                f"cannot write {self.checkpoint_path}: {_describe_os_error(error)}; the previous checkpoint "
                f"is intact: free space and resume with --resume {self.path}"
            ) from error


def checkpoint_iteration(arrays: Mapping[str, np.ndarray], path: Path) -> int:
    """The checkpoint's ``trainer.iteration``: a non-negative integer scalar, else ``RunError``."""
    value = arrays.get("trainer.iteration")
    if value is None:
        raise RunError(f"checkpoint {path} is corrupted: it has no trainer.iteration")
    value = np.asarray(value)
    if value.shape != () or not np.issubdtype(value.dtype, np.integer) or int(value) < 0:
        raise RunError(
            f"checkpoint {path} is corrupted: trainer.iteration is {value.dtype}{list(value.shape)} "
            f"{value.tolist()!r}, expected a non-negative integer"
        )
    return int(value)


def _check_row(row: object, index: int, where: str) -> None:
    if not isinstance(row, dict):
        raise RunError(f"{where} is damaged: a {type(row).__name__}, not a JSON object")
    for name in ROW_INTEGERS:
        value = row.get(name)
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
            raise RunError(f"{where} is damaged: {name} = {value!r}, expected a non-negative integer")
    if row["iteration"] != index:
        raise RunError(f"{where} is damaged: iteration {row['iteration']}, expected {index}")
    cost = row.get("cost")
    if cost is not None and (isinstance(cost, bool) or not isinstance(cost, numbers.Real)):
        raise RunError(f"{where} is damaged: cost = {cost!r}, expected a number or null")


def _cut_back(descriptor: int, length: int) -> None:
    with contextlib.suppress(OSError):  # a half row is what a crash leaves too: resuming cuts it
        os.ftruncate(descriptor, length)


def _write_atomically(path: Path, data: bytes) -> None:
    temporary = path.with_name(path.name + ".tmp")
    try:
        with open(temporary, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except OSError:
        temporary.unlink(missing_ok=True)
        raise
