"""What every test shares: the markers (slow, browser, ray; registered in pyproject.toml) and a persistent
JAX compilation cache for the run.

The cache lives in pytest's cache directory (``.pytest_cache/d/jax``, so a clean clone starts cold) and
reaches the subprocesses the tests start through ``GES_DRS_COMPILE_CACHE`` (``app.compile_cache``): the
CLI and dashboard processes that many tests launch compile the same programs, and each then reads them
back instead of compiling again. A ``GES_DRS_COMPILE_CACHE`` already set (``off`` included) is kept:
``.ci/run`` sets one that outlives the clone, so that CI's runs on one machine share their programs.
"""

from __future__ import annotations

import os

import pytest

from app.compile_cache import CACHE_ENV, enable_compilation_cache


def pytest_configure(config: pytest.Config) -> None:
    if CACHE_ENV not in os.environ and config.cache is not None:
        os.environ[CACHE_ENV] = str(config.cache.mkdir("jax"))
    enable_compilation_cache()


# Timing-sensitive files: every test in them is ``serial`` (the README's test command runs those alone,
# after the rest has run over every core), since a loaded machine delays the replies they time.
SERIAL_FILES = (
    "test_hardware_realtime.py",
    "test_hardware_rig.py",
    "test_hardware_episode.py",
    "test_hardware_emulator.py",
    "test_firmware_host.py",
    "test_trainer_hardware.py",
    "test_dashboard_session.py",
)


# Files whose tests share a costly module-scoped fixture besides the browser (a local Ray instance).
SHARED_FIXTURE_FILES = ("test_experiments_ray.py",)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every test that opens a page gets the ``browser`` marker (``-m "not browser"`` leaves them out);
    the timing-sensitive ones get ``serial``. The browser tests of one file, and the tests of the
    ``SHARED_FIXTURE_FILES``, share one worker (``xdist_group``, under ``--dist loadgroup``): each
    file's Chromium, dashboard or Ray instance is started once, not once on each of two workers."""
    for item in items:
        if "browser" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.browser)
            item.add_marker(pytest.mark.xdist_group(item.path.name))
        elif item.path.name in SHARED_FIXTURE_FILES:
            item.add_marker(pytest.mark.xdist_group(item.path.name))
        if item.path.name in SERIAL_FILES:
            item.add_marker(pytest.mark.serial)
