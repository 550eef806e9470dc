"""The dashboard end to end: ``ges-drs dashboard`` in a subprocess on a free port, driven by Playwright in
Debian's Chromium (``.ci/run`` installs the ``chromium`` package when it is missing).

Every page only ever contacts 127.0.0.1; in ``--share-lan`` mode the server binds 0.0.0.0 and the test
still connects through 127.0.0.1.
"""

from __future__ import annotations

import io
import re
import time

import numpy as np
import pytest
from PIL import Image

from app.dashboard.choices import DASHBOARD_DEFAULTS as DEFAULTS
from tests.dashboard.browser_support import (
    CHROMIUM,
    START_S,
    DashboardProcess,
    alpha_field,
    open_page,
    text_field,
    type_into,
)
from tests.support import wait_for

pytestmark = [
    pytest.mark.timeout(240),
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="Debian's chromium is not installed (.ci/run installs it)"
    ),
]


@pytest.fixture(scope="class")
def dashboard(tmp_path_factory):
    process = DashboardProcess(tmp_path_factory.mktemp("runs"))
    yield process
    process.stop()


@pytest.fixture(scope="class")
def page(browser, dashboard):
    """The presenter's page, kept open across the tests of the local dashboard (loading one costs seconds)."""
    presenter = open_page(browser, dashboard.url)
    yield presenter
    presenter.close()


class TestLocalDashboard:
    """The default dashboard on 127.0.0.1: one process and one presenter page for the whole class, closed
    before the classroom-mode test so that its browser does not render two scenes at once."""

    def test_the_page_loads_and_the_scene_is_not_blank(self, page, dashboard):
        dashboard.wait_for_rows(lambda rows: len(rows) >= 2, timeout=START_S)
        time.sleep(1.5)  # a replay of the latest centroid has reached the scene
        # The page's pixels inside the canvas's box: a locator's screenshot first waits for the element to
        # hold still over two animation frames, which timed out once on a loaded CI machine (28 s).
        box = page.locator("canvas").first.bounding_box()
        png = page.screenshot(clip=box, timeout=60_000)
        pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3).astype(int)
        background = np.median(pixels, axis=0)
        drawn = np.abs(pixels - background).sum(axis=1) > 30
        rod_red = (pixels[:, 0] > 150) & (pixels[:, 1] < 110) & (pixels[:, 2] < 90)
        assert drawn.mean() > 0.02, f"only {drawn.mean():.2%} of the canvas differs from its background"
        assert rod_red.sum() > 50, "the pendulum's rod and bob are not drawn"
        assert len(np.unique(pixels // 16, axis=0)) > 20
        assert page.get_by_text("centroid cost · pendulum").count() >= 1

    def test_typing_alpha_changes_the_alpha_in_the_log(self, page, dashboard):
        before = len(dashboard.rows())
        type_into(alpha_field(page), "0.2")
        rows = dashboard.wait_for_rows(lambda rows: rows and rows[-1]["alpha"] == 0.2)
        assert all(row["alpha"] == DEFAULTS.alpha for row in rows[:before])
        assert rows[-1]["config_version"] >= 1

    def test_the_toi_checkbox_is_hidden_on_the_pendulum(self, page, dashboard):
        # TOI is a mass-spring contact rule: on the pendulum the box would change nothing, so it is hidden
        # (tests/dashboard/test_dashboard_lesson.py flips it on robotB and finds it in the log).
        assert dashboard.rows()[-1]["toi"] is False
        assert page.get_by_label("TOI contact fix").is_hidden()

    def test_pause_stops_new_rows(self, page, dashboard):
        page.get_by_role("button", name="Pause").click()
        page.get_by_text("Paused").first.wait_for(timeout=30_000)
        time.sleep(1.5)  # the iteration in flight when Pause arrived finishes and is logged
        paused = len(dashboard.rows())
        time.sleep(2.5)
        assert len(dashboard.rows()) == paused

    @pytest.mark.serial  # "mid-edit" is within the typing delay: a loaded machine can outlast it
    def test_a_browser_leaving_mid_edit_changes_nothing(self, browser, page, dashboard):
        leaving = open_page(browser, dashboard.url)
        leaving.get_by_label("σ", exact=True).fill("0.5")
        leaving.close()  # before the typed value is committed
        page.get_by_role("button", name="Start").click()
        rows_before = len(dashboard.rows())
        rows = dashboard.wait_for_rows(lambda rows: len(rows) >= rows_before + 2)
        assert {row["sigma"] for row in rows} == {DEFAULTS.sigma}
        assert page.get_by_label("σ", exact=True).input_value() == str(DEFAULTS.sigma)
        page.get_by_role("button", name="Pause").click()

    def test_connect_reports_the_rig_and_the_next_iteration_runs_on_it(self, page, dashboard):
        page.get_by_label("evaluation").click()
        page.get_by_role("option", name="Hardware rig").click()
        page.get_by_role("button", name="Connect").click()  # the port field is empty: the built-in emulator
        connected = r"^rig: connected to /dev/pts/\d+ \(emulator, firmware 'ges-drs emulator', max current"
        page.get_by_text(re.compile(connected)).wait_for(timeout=30_000)
        assert page.get_by_label("evaluation").input_value() == "Hardware rig"
        page.get_by_role("button", name="Step").click()
        dashboard.wait_for_rows(lambda rows: rows[-1]["backend"] == "hardware")


@pytest.fixture(scope="module")
def shared_dashboard(tmp_path_factory):
    process = DashboardProcess(tmp_path_factory.mktemp("shared-runs"), "--share-lan", "--no-autostart")
    token = process.wait_for_line(lambda line: line.startswith("presenter token:")).split(":", 1)[1].strip()
    yield process, token
    process.stop()


def slider_is_disabled(page, label: str) -> bool:
    slider = page.locator(f"xpath=//label[normalize-space()='{label}']/ancestor::div[.//input][1]")
    return slider.locator(".mantine-Slider-trackContainer").get_attribute("data-disabled") == "true"


def test_in_share_lan_mode_a_browser_without_the_token_cannot_change_alpha(browser, shared_dashboard):
    process, token = shared_dashboard
    page = open_page(browser, process.url)
    # The panel is built first and then locked for a viewer without the token, within a moment of the
    # page's load (the server refuses changes in between all the same: below).
    locked = wait_for(
        lambda: slider_is_disabled(page, "α") and page.get_by_label("σ", exact=True).is_disabled(), 10.0
    )
    assert locked and page.get_by_role("button", name="Pause").is_disabled()
    # viser leaves a disabled slider's number box typeable, and a student could re-enable any field in
    # the page: the server must refuse both.
    type_into(alpha_field(page), "0.2")
    sigma = page.get_by_label("σ", exact=True)
    sigma.evaluate("element => element.removeAttribute('disabled')")
    type_into(sigma, "0.4")
    page.get_by_text("enter the presenter token to change anything").first.wait_for(timeout=20_000)
    assert alpha_field(page).input_value() == str(DEFAULTS.alpha)
    # With the token, the same browser becomes the presenter: one Step shows what the refused changes
    # did to the settings (nothing), then α changes.
    text_field(page, "token").fill(token)
    page.get_by_role("button", name="Unlock").click()
    page.get_by_text("you are the presenter").wait_for(timeout=20_000)
    assert not slider_is_disabled(page, "α") and not page.get_by_label("σ", exact=True).is_disabled()
    page.get_by_role("button", name="Step").click()
    (first,) = process.wait_for_rows(lambda rows: len(rows) == 1, timeout=START_S)
    assert (first["alpha"], first["sigma"], first["config_version"]) == (DEFAULTS.alpha, DEFAULTS.sigma, 0)
    type_into(alpha_field(page), "0.3")
    time.sleep(1.0)  # the typed value is committed once typing stops
    page.get_by_role("button", name="Step").click()
    rows = process.wait_for_rows(lambda rows: len(rows) == 2)
    assert rows[1]["alpha"] == 0.3
    page.close()
