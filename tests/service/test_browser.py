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
    belief = browser.find_element(By.ID, "belief").text  # the settings, defaults filled in
    assert belief == "update laplace, sharing per-site, vbis_samples 256"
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
    browser.execute_script("window.scrollTo(0, 0)")  # the top of the page, not the form
    browser.save_screenshot(str(shot))
    assert shot.stat().st_size > 10_000
    if os.environ.get("OACMAB_SCREENSHOT"):  # to refresh the README's picture
        shutil.copy(shot, os.environ["OACMAB_SCREENSHOT"])


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_the_page_explains_its_choices(db_url: str, browser: WebDriver, tmp_path: Path) -> None:
    """A mission flown by the simulated lander and scientists, then one report by hand: the
    page's EFE split, predicted labels, psi over time, axes, stale score, reporters and
    paginated log are shown, and equal what the API says."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.select import Select
    from selenium.webdriver.support.ui import WebDriverWait

    from oacmab.service.simulate import ApiClient, SimulatedWorld, run_simulation
    from oacmab.service.store import Store
    from oacmab.sim.specs import ChannelSpec

    from .conftest import EXAMPLE, make_mission

    assert 'simulated_users = ["sim-scientists"]' in EXAMPLE.read_text(encoding="utf-8")
    m = make_mission(db_url, EXAMPLE)
    store = Store(db_url)
    sim_token = store.create_token(m.name, "scientist", "sim-scientists")
    store.close()
    server = LiveServer(db_url, tmp_path / "server.log")
    server.start()
    try:
        robot, sims = ApiClient(server.url, m.tokens["robot"]), ApiClient(server.url, sim_token)
        horizon = 16  # reports arrive after steps 6, 10 and 14: 12 of them
        run_simulation(robot, sims, m.name, SimulatedWorld(3, horizon, ChannelSpec(fp_rate=0.2)))
        robot.close()
        sims.close()
        base = f"{server.url}/api/missions/{m.name}"
        viewer = {"Authorization": f"Bearer {m.tokens['viewer']}"}

        def api(path: str) -> dict:
            return httpx.get(base + path, headers=viewer, timeout=30).json()

        wait = WebDriverWait(browser, 30)
        browser.get(server.url + "/")
        browser.find_element(By.ID, "token").send_keys(m.tokens["scientist"])
        browser.find_element(By.ID, "signin-button").click()

        # the page redraws every 2 s: read it in one script each time (never a stale element)
        def cells(table: str) -> list[list[str]]:
            return browser.execute_script(
                "return [...document.querySelectorAll(arguments[0])].map("
                "r => [...r.querySelectorAll('td')].map(td => td.textContent))",
                f"#{table} tbody tr",
            )

        def attrs(selector: str, *names: str) -> list[dict[str, str]]:
            return browser.execute_script(
                "return [...document.querySelectorAll(arguments[0])].map(e => Object.fromEntries("
                "arguments[1].map(n => [n, n === 'text' ? e.textContent : e.getAttribute(n)])))",
                selector,
                list(names),
            )

        def shows(ex: dict) -> bool:
            want = [f"{s['efe']:.4f}" for s in ex["sites"]]
            return [r[4] for r in cells("explain")] == want

        ex = api("/explain")
        wait.until(lambda b: shows(ex))
        # why this site: risk + ambiguity = EFE per site, the least one highlighted
        for row, s in zip(cells("explain"), ex["sites"], strict=True):
            assert row[1:] == [s["name"], f"{s['risk']:.4f}", f"{s['ambiguity']:.4f}",
                               f"{s['efe']:.4f}"]  # fmt: skip
            assert s["risk"] + s["ambiguity"] == pytest.approx(s["efe"], rel=1e-15)
        best = min(range(5), key=lambda k: ex["sites"][k]["efe"])
        chosen = attrs("#explain tbody tr.chosen", "data-site")
        assert chosen == [{"data-site": str(best)}]
        bars = attrs("#efe-chart rect.bar", "data-site", "class", "data-value")
        assert len(bars) == 10
        for bar in bars:
            site = ex["sites"][int(bar["data-site"])]
            term = "risk" if "risk" in bar["class"] else "ambiguity"
            assert float(bar["data-value"]) == site[term]
        assert len(attrs("#efe-chart circle.efe-mark", "cx")) == 5
        # the score of the last decision is stale: a reading came after it
        assert ex["score_stale"] and ex["last_decision"] < ex["n_events"]
        assert browser.find_element(By.ID, "score-stale").is_displayed()
        assert all(r[6].endswith("(stale)") for r in cells("sites"))
        # predicted label distributions, and psi = the preferred label's column
        for row, s in zip(cells("predicted"), ex["sites"], strict=True):
            assert row[2:6] == [f"{p:.3f}" for p in s["predicted"]]
        head = [a["text"] for a in attrs("#predicted thead th", "text")]
        assert head[2] == "p(salts) = ψ"
        # psi over time: one line per site, one point per decision
        lines = attrs("#psi-history-chart polyline.psi-line", "points")
        assert len(lines) == 5
        assert all(len(ln["points"].split()) == horizon for ln in lines)
        assert ex["history"]["steps"] == list(range(1, horizon + 1))
        # axes with ticks and numeric tick labels on every chart
        for chart in ("decisions-chart", "psi-chart", "psi-history-chart", "efe-chart"):
            assert attrs(f"#{chart} line.y-tick", "y1")
        labels = attrs("#psi-history-chart text.x-tick-label", "text")
        steps = [int(t["text"]) for t in labels]
        assert len(steps) >= 3 and steps == sorted(steps) and steps[-1] <= horizon
        y = [t["text"] for t in attrs("#psi-chart .y-tick-label", "text")]
        assert y[0] == "0" and y[-1] == "1"
        # the reporters, simulated ones named as such, with the FP assumed for them
        assert cells("reporters") == [["sim-scientists", "simulated", "assumed (fusion FP)",
                                       "0.200", "12"]]  # fmt: skip
        # a report by hand: the terms are recomputed, the log shows it first, on 2 pages
        Select(browser.find_element(By.ID, "report-site")).select_by_visible_text("crater")
        Select(browser.find_element(By.ID, "report-label")).select_by_visible_text("salts")
        browser.find_element(By.ID, "report-button").click()
        wait.until(lambda b: "fused" in b.find_element(By.ID, "report-result").text)
        after = api("/explain")
        assert after["terms_of_event"] == ex["n_events"] + 1
        assert after["sites"][1]["efe"] != ex["sites"][1]["efe"]  # crater's belief changed
        wait.until(lambda b: shows(after))
        log = api("/reports?page=1&per_page=10")
        assert log["total"] == 13 and log["pages"] == 2
        wait.until(lambda b: b.find_element(By.ID, "reports-page").text.startswith("page 1 of 2"))
        first = cells("reports")
        assert len(first) == 10 and first[0][2:5] == ["scientist-1", "crater", "salts"]
        for row, r in zip(first, log["reports"], strict=True):
            assert row[0] == str(r["event_id"]) and row[5] == f"{r['gamma1']:.3f}"
            assert row[2] == r["user"] + (" (simulated)" if r["simulated"] else "")
        assert all(row[2] == "sim-scientists (simulated)" for row in first[1:])
        reporters = {r[0]: r for r in cells("reporters")}
        assert reporters["scientist-1"][1] == "human"
        height = browser.execute_script("return document.body.scrollHeight")
        browser.set_window_size(1280, height + 200)
        browser.execute_script("window.scrollTo(0, 0)")
        shot = tmp_path / "mission-page-explained.png"
        browser.save_screenshot(str(shot))
        assert shot.stat().st_size > 10_000
        if os.environ.get("OACMAB_EXPLAINED_SCREENSHOT"):  # the docs' picture
            shutil.copy(shot, os.environ["OACMAB_EXPLAINED_SCREENSHOT"])
        browser.find_element(By.ID, "reports-next").click()
        wait.until(lambda b: b.find_element(By.ID, "reports-page").text.startswith("page 2 of 2"))
        older = cells("reports")
        page2 = api("/reports?page=2&per_page=10")["reports"]
        assert [r[0] for r in older] == [str(r["event_id"]) for r in page2] and len(older) == 3
    finally:
        server.stop()


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_the_page_of_a_shared_belief(db_url: str, browser: WebDriver, tmp_path: Path) -> None:
    """A mission with a shared belief and readings of one site only: the page names the
    settings and predicts every site, the unvisited ones too, as the API does, from the one
    belief (moved from the prior by the readings)."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from .conftest import make_mission
    from .test_belief import example, toml

    path = tmp_path / "m.toml"
    path.write_text(toml(example(belief={"sharing": "shared"})))
    m = make_mission(db_url, path)
    server = LiveServer(db_url, tmp_path / "server.log")
    server.start()
    try:
        base = f"{server.url}/api/missions/{m.name}"
        viewer = {"Authorization": f"Bearer {m.tokens['viewer']}"}
        robot = {"Authorization": f"Bearer {m.tokens['robot']}"}
        prior = httpx.get(f"{base}/explain", headers=viewer, timeout=30).json()
        for t in range(4):  # readings of site 0 only
            r = httpx.post(
                f"{base}/observations",
                json={"site": 0, "label": t % 2},
                headers={**robot, "Idempotency-Key": f"o{t}"},
                timeout=30,
            )
            assert r.status_code == 201
        ex = httpx.get(f"{base}/explain", headers=viewer, timeout=30).json()
        for k in range(1, 5):  # never visited, predicted from what site 0 showed
            assert ex["sites"][k]["visits"] == 0
            assert ex["sites"][k]["predicted"] != prior["sites"][k]["predicted"]
        wait = WebDriverWait(browser, 30)
        browser.get(server.url + "/")
        browser.find_element(By.ID, "token").send_keys(m.tokens["viewer"])
        browser.find_element(By.ID, "signin-button").click()

        def predicted() -> list[list[str]]:
            return browser.execute_script(
                "return [...document.querySelectorAll('#predicted tbody tr')].map("
                "r => [...r.querySelectorAll('td')].map(td => td.textContent))"
            )

        want = [[f"{p:.3f}" for p in s["predicted"]] for s in ex["sites"]]
        wait.until(lambda b: [row[2:6] for row in predicted()] == want)
        belief = browser.find_element(By.ID, "belief").text
        assert belief == "update laplace, sharing shared, vbis_samples 256"
    finally:
        server.stop()
