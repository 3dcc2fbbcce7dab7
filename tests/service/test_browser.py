"""The web page in a real headless Chromium (Debian's chromium + chromium-driver, Selenium)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import httpx
import pytest

from .conftest import LiveServer, Mission, required

if TYPE_CHECKING:
    from selenium.webdriver.chrome.webdriver import WebDriver

CHROMIUM, DRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"


@pytest.fixture
def browser() -> Iterator[WebDriver]:
    if not (os.access(CHROMIUM, os.X_OK) and os.access(DRIVER, os.X_OK)):
        if required():
            pytest.fail("chromium and chromium-driver must be installed in CI")
        pytest.skip("chromium / chromedriver not installed")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--disable-gpu",
        "--window-size=1280,1100",
    ):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(DRIVER), options=opts)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_sign_in_report_and_see_gamma1(
    live: tuple[LiveServer, Mission],
    browser: WebDriver,
    tmp_path: Path,
) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.select import Select
    from selenium.webdriver.support.ui import WebDriverWait

    server, m = live
    base = f"{server.url}/api/missions/{m.name}"
    robot = {"Authorization": f"Bearer {m.tokens['robot']}"}
    for t in range(6):  # a few steps of the lander, so the charts have something to show
        d = httpx.post(
            f"{base}/decisions", headers={**robot, "Idempotency-Key": f"d{t}"}, timeout=30
        ).json()
        httpx.post(
            f"{base}/observations",
            json={"site": d["site"], "label": t % 4},
            headers={**robot, "Idempotency-Key": f"o{t}"},
            timeout=30,
        )
    wait = WebDriverWait(browser, 30)
    browser.get(server.url + "/")
    browser.find_element(By.ID, "token").send_keys(m.tokens["scientist"])
    browser.find_element(By.ID, "signin-button").click()
    wait.until(ec.visibility_of_element_located((By.ID, "sites")))
    wait.until(lambda b: len(b.find_elements(By.CSS_SELECTOR, "#sites tbody tr")) == 5)
    assert len(browser.find_elements(By.CSS_SELECTOR, "#sites tbody tr.chosen")) == 1
    assert len(browser.find_elements(By.CSS_SELECTOR, "#decisions-chart circle")) == 6
    Select(browser.find_element(By.ID, "report-site")).select_by_visible_text("crater")
    Select(browser.find_element(By.ID, "report-label")).select_by_visible_text("salts")
    browser.find_element(By.ID, "report-button").click()
    wait.until(lambda b: b.find_elements(By.CSS_SELECTOR, "#reports tbody tr"))
    row = browser.find_element(By.CSS_SELECTOR, "#reports tbody tr")
    cells = [td.text for td in row.find_elements(By.TAG_NAME, "td")]
    events = httpx.get(
        f"{base}/events", headers={"Authorization": f"Bearer {m.tokens['viewer']}"}, timeout=30
    ).json()
    report = [e for e in events if e["kind"] == "report"]
    assert len(report) == 1 and report[0]["user"] == "scientist-1"
    assert cells[0] == str(report[0]["event_id"])
    assert cells[2:5] == ["scientist-1", "crater", "salts"]
    assert cells[5] == f"{report[0]['gamma1']:.3f}"
    assert "fused" in browser.find_element(By.ID, "report-result").text
    shot = tmp_path / "mission-page.png"
    browser.save_screenshot(str(shot))
    assert shot.stat().st_size > 10_000
    if os.environ.get("OACMAB_SCREENSHOT"):  # to refresh the README's picture
        shutil.copy(shot, os.environ["OACMAB_SCREENSHOT"])
