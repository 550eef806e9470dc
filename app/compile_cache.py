"""A persistent JAX compilation cache, so that the second start of the dashboard skips XLA compilation.

Compiling the first iteration (the shooting surrogate's T_sim DRS steps, the replay's rollouts) takes
most of a cold start. JAX can keep compiled executables on disk; by default it writes only programs that
took more than a second to compile and leaves small ones out, so the thresholds are lowered to cache every
program. The directory is the user's cache directory (``$XDG_CACHE_HOME/ges-drs/jax``, else
``~/.cache/ges-drs/jax``; ``~/Library/Caches`` on macOS, ``%LOCALAPPDATA%`` on Windows). It is not
size-bounded: JAX's eviction takes a file lock and rewrites an access time on every read (3 ms each here,
0.2 s for a start's 60 programs), and the entries are small (about 14 kB: a hundred configurations of
the dashboard take a few MB).

``GES_DRS_COMPILE_CACHE=off`` switches it off; any other value is the directory to use.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

CACHE_ENV = "GES_DRS_COMPILE_CACHE"


def user_cache_root() -> Path:
    """The platform's per-user cache directory."""
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches"
    if sys.platform.startswith("win") and os.environ.get("LOCALAPPDATA"):
        return Path(os.environ["LOCALAPPDATA"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")


def cache_directory() -> Path | None:
    """Where the cache lives, or None when ``GES_DRS_COMPILE_CACHE=off``."""
    chosen = os.environ.get(CACHE_ENV, "").strip()
    if chosen.lower() in ("off", "0", "no", "false"):
        return None
    return Path(chosen).expanduser() if chosen else user_cache_root() / "ges-drs" / "jax"


def enable_compilation_cache() -> Path | None:
    """Point JAX at the persistent cache (before the first compilation); the directory, or None when it is
    off or cannot be created (then JAX compiles as before: a cache is no reason to refuse to start)."""
    return use_cache_directory(cache_directory())


def active_cache_directory() -> str | None:
    """The directory this process's JAX caches its programs in (None when off, or JAX not loaded): what a
    worker process it starts is pointed at, so that a sweep's workers share the command's cache."""
    jax = sys.modules.get("jax")
    return None if jax is None else jax.config.jax_compilation_cache_dir


def use_cache_directory(directory: str | Path | None) -> Path | None:
    """Cache every program JAX compiles in ``directory``; the directory, or None (nothing cached) when it is
    None or cannot be created."""
    if directory is None:
        return None
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return directory
