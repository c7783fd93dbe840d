"""The operator station in Debian's Chromium, driven by its chromedriver
(Selenium): an operator picks an approved test, types the serial, starts,
sees the steps and the plots advance, answers a fixture prompt, and reads
the outcome in big letters; a browser that reconnects mid-run shows the run
as it stands; Abort asks first, then stops the run. The whole calibration
in three mountings, to PASS or FAIL, is under the `slow` marker."""

from __future__ import annotations

import shutil

import pytest

from tests.station_server import FULL, PROMPTS, station_server

pytest.importorskip("selenium")


def _driver_paths() -> tuple[str, str]:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if browser is None or driver is None:
        pytest.skip("no Chromium and chromedriver here (Debian's chromium and chromium-driver; .ci/run installs them)")
    return browser, driver


@pytest.fixture
def browser(tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    binary, driver = _driver_paths()
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1300,1000"):
        options.add_argument(flag)
    opened = webdriver.Chrome(service=Service(executable_path=driver), options=options)
    opened.set_page_load_timeout(60)
    yield opened
    opened.quit()


def _wait(browser, condition, timeout: float = 120):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(browser, timeout, poll_frequency=0.05).until(lambda b: condition(b))


def _start(browser, base: str, test: int, serial: str) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    browser.get(base + "/")
    _wait(browser, lambda b: _body(b, "data-connected") == "yes", 30)
    Select(browser.find_element(By.ID, "test")).select_by_value(str(test))
    field = browser.find_element(By.CSS_SELECTOR, "input.serial")
    field.send_keys(serial)
    browser.find_element(By.ID, "start-button").click()


def _body(browser, attribute: str) -> str:
    from selenium.webdriver.common.by import By

    return browser.find_element(By.TAG_NAME, "body").get_attribute(attribute) or ""


def _phase(browser) -> str:
    return _body(browser, "data-phase")


SHORT_WITH_PROMPT = """
procedure: short-with-prompt
defaults:
  position: {settle: {tolerance: 0.01 deg, time: 0.5 s}, record: 20 s}
steps:
  - position: {attitude: {up: +x}}
  - position: {attitude: {up: +y}}
  - prompt: {message: turn the cube, fixture: {mount: {x: +z, y: -y, z: +x}}}
  - position: {attitude: {up: +z}}
  - position: {attitude: {up: -x}}
"""


def test_an_operator_answers_a_prompt_and_a_reconnect_mid_run_shows_the_run_as_it_stands(browser, tmp_path):
    from selenium.webdriver.common.by import By

    (tmp_path / "short.yaml").write_text(SHORT_WITH_PROMPT)
    approved = tmp_path / "approved.yaml"
    approved.write_text("approved:\n  - {name: Short with a prompt, procedure: short.yaml, approved_by: eng}\n")
    with station_server(tmp_path / "runs", approved=approved, speed=10) as base:
        _start(browser, base, 0, "BR-0")
        _wait(browser, lambda b: b.find_element(By.ID, "prompt").is_displayed())
        assert browser.find_element(By.ID, "prompt-message").text == "turn the cube"
        assert len(browser.find_elements(By.CSS_SELECTOR, "#steps li.complete")) == 2
        assert int(_body(browser, "data-points")) > 100  # two 20 s positions plotted, 20 points a second
        # a reload while the run waits (a browser closed and opened again): the run, its steps and its prompt as they stand
        browser.refresh()
        _wait(browser, lambda b: _body(b, "data-connected") == "yes", 30)
        assert _phase(browser) == "running" and browser.find_element(By.ID, "prompt").is_displayed()
        assert len(browser.find_elements(By.CSS_SELECTOR, "#steps li.complete")) == 2
        assert int(_body(browser, "data-points")) > 100 and browser.find_element(By.ID, "serials").text == "imu1: BR-0"
        browser.find_element(By.ID, "prompt-done").click()
        _wait(browser, lambda b: not b.find_element(By.ID, "prompt").is_displayed())
        _wait(browser, lambda b: len(b.find_elements(By.CSS_SELECTOR, "#steps li.running")) == 1)
        assert 0 <= float(_body(browser, "data-delay")) < 1.0  # the benchmark measures the delay properly
        _wait(browser, lambda b: _phase(b) == "done")
        # no limits and no analyses in this procedure: nothing was evaluated, and the screen says so
        assert browser.find_element(By.ID, "outcome").text == "NOT EVALUATED"
        assert len(browser.find_elements(By.CSS_SELECTOR, "#steps li.complete")) == 5
    # who answered the prompt, and when, is in the run file with the step
    import h5py

    (run,) = (tmp_path / "runs").glob("*.h5")
    with h5py.File(run) as f:
        prompt = f["steps"]["0002"].attrs
        assert prompt["kind"] == "prompt" and prompt["answered_by"] == "local at the station screen"
        assert str(prompt["answered_utc"]).endswith("Z")


@pytest.mark.slow
def test_an_operator_runs_a_calibration_in_three_mountings_to_its_outcome(browser, tmp_path):
    from selenium.webdriver.common.by import By

    # 20x: a stall of the loaded machine between two steps stays within the run check's 5 s of bench time
    with station_server(tmp_path / "runs", speed=20) as base:
        _start(browser, base, PROMPTS, "BR-1")
        for _ in range(3):  # the three mountings
            _wait(browser, lambda b: b.find_element(By.ID, "prompt").is_displayed() or _phase(b) == "done")
            assert "Mount the IMU" in browser.find_element(By.ID, "prompt-message").text
            browser.find_element(By.ID, "prompt-done").click()
            _wait(browser, lambda b: not b.find_element(By.ID, "prompt").is_displayed())
        _wait(browser, lambda b: _phase(b) == "done", 300)
        outcome = browser.find_element(By.ID, "outcome")
        shown = outcome.text
        assert shown in ("PASS", "FAIL", "CONDITIONAL") and outcome.is_displayed()
        assert outcome.value_of_css_property("font-size") == "72px"  # big letters: 4.5em of 16px
        links = {a.text: a.get_attribute("href") for a in browser.find_elements(By.CSS_SELECTOR, "#result-links a")}
        assert {"acceptance record", "HTML report", "BR-1/calibration.json", "BR-1/calibration.h"} <= set(links)
        browser.get(links["acceptance record"])
        assert '"serial": "BR-1"' in browser.page_source and f'"outcome": "{shown.lower()}"' in browser.page_source


def test_abort_asks_first_then_stops_the_run(browser, tmp_path):
    from selenium.webdriver.common.by import By

    with station_server(tmp_path / "runs", speed=20) as base:
        _start(browser, base, FULL, "BR-2")
        _wait(browser, lambda b: len(b.find_elements(By.CSS_SELECTOR, "#steps li.complete")) >= 2)
        browser.find_element(By.ID, "abort").click()
        browser.switch_to.alert.dismiss()  # asked, and said no: the run goes on
        _wait(browser, lambda b: len(b.find_elements(By.CSS_SELECTOR, "#steps li.complete")) >= 3)
        assert _phase(browser) == "running"
        browser.find_element(By.ID, "abort").click()
        browser.switch_to.alert.accept()
        _wait(browser, lambda b: _phase(b) == "done", 120)
        assert browser.find_element(By.ID, "outcome").text == "ABORTED"
        assert "aborted by local at the station screen" in browser.find_element(By.ID, "result-reason").text
