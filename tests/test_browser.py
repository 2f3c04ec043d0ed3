"""The run browser (issue 19 item 6) in a real headless browser: Debian's chromium, driven through its
chromedriver by selenium. The page is opened from disk (no server), a column is sorted, the table
filtered, a run clicked, and what is shown is checked; the screenshot is kept in the test's folder."""
from __future__ import annotations

import os
import shutil

import pytest

from pipeline.cli import main

from .helpers import SMALL_DETERMINISTIC, noisy, write_spec

CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")


@pytest.fixture
def browser():
    if not (CHROMIUM and DRIVER):
        if os.environ.get("CI"):
            pytest.fail("chromium and chromedriver must be installed (.ci/run installs Debian's packages)")
        pytest.skip("no chromium and chromedriver here (Debian: apt-get install chromium chromium-driver)")
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,1000"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(DRIVER), options=options)
    yield driver
    driver.quit()


def test_the_run_browser_sorts_filters_and_shows_a_run(project, capsys, browser, tmp_path):
    from selenium.webdriver.common.by import By

    write_spec(project / "experiments", SMALL_DETERMINISTIC, "det.toml")
    spec = write_spec(project / "experiments", noisy(seeds=2), "noisy.toml")
    assert main(["run", "experiments/det.toml"]) == 0 and main(["run", str(spec)]) == 0
    assert main(["run", str(spec), "--set", "sweep.seeds=3", "--name", "noisy"]) == 0   # a second run of noisy
    assert main(["figures"]) == 0   # the figures of the datasets as they are (make would rerun the spec)
    assert main(["report", "--html"]) == 0
    page = project / "results" / "index.html"
    assert "index.html: written" in capsys.readouterr().out
    browser.get(page.as_uri())

    def column(key):
        return [td.get_attribute("data-sort") for td in browser.find_elements(By.CSS_SELECTOR, f'td[data-key="{key}"]')
                if td.is_displayed()]

    assert column("name") == ["det_small", "noisy", "noisy"]   # the history's order
    header = browser.find_element(By.CSS_SELECTOR, 'th[data-key="cells_total"]')
    header.click()
    assert column("cells_total") == sorted(column("cells_total"), key=float) and "asc" in header.get_attribute("class")
    header.click()
    assert column("cells_total") == sorted(column("cells_total"), key=float, reverse=True)
    browser.find_element(By.ID, "filter").send_keys("noisy")
    assert column("name") == ["noisy", "noisy"]
    second = [tr for tr in browser.find_elements(By.CSS_SELECTOR, "#runs tbody tr")
              if tr.is_displayed() and "sweep.seeds=3" in tr.text]
    assert len(second) == 1
    second[0].click()
    detail = browser.find_element(By.ID, "detail").text
    assert "What changed since the previous run of noisy" in detail
    assert "overrides: - -> sweep.seeds=3" in detail and "spec_hash:" in detail
    assert "seeds = 3" in browser.find_element(By.ID, "spec").text   # the dataset's effective spec
    images = browser.find_elements(By.CSS_SELECTOR, "#detail img")
    assert any(img.get_attribute("alt") == "fig3.png" for img in images)
    assert all(browser.execute_script("return arguments[0].naturalWidth", img) > 100 for img in images)   # they load
    shot = tmp_path / "run-browser.png"
    assert browser.save_screenshot(str(shot)) and shot.stat().st_size > 10_000
    print(f"screenshot: {shot}")


def test_the_page_is_not_written_over_a_file_drumflow_did_not_write(project, capsys):
    page = project / "results" / "index.html"
    page.write_text("<html>my own page</html>")
    assert main(["report", "--html"]) == 2
    assert "index.html" in capsys.readouterr().err and page.read_text() == "<html>my own page</html>"
