"""The report in a real browser: Debian's headless Chromium, network cut off and watched."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from browser import remote, requested_urls

from carma.view import build_report, load_run


def _not_blank(png: bytes) -> tuple[float, int]:
    """Grey-level spread and number of distinct colours of a screenshot."""
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[0] > 100 and image.shape[1] > 100
    colours = np.unique(image.reshape(-1, 3)[::7], axis=0)
    return float(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).std()), len(colours)


def test_click_a_prompt_offline(demo_run: Path, chromium: Any, tmp_path: Path) -> None:
    """The default tier's browser test: the demo run's report, clicked through offline."""
    from selenium.webdriver.common.by import By

    report = build_report(demo_run)
    view = load_run(demo_run)
    written = next(p for p in view.prompts if p.outcome == "written")
    missed = next(i for i, m in enumerate(view.ground_truth) if m.status == "missed")
    with chromium(tmp_path / "profile") as driver:
        requested_urls(driver)  # the browser's own start page, before ours
        driver.get(report.as_uri())
        assert driver.title.startswith("carma run")
        detail = driver.find_element(By.ID, "detail")
        assert "Click a prompt" in detail.text
        # the prompt's mark on the timeline
        driver.find_element(By.CSS_SELECTOR, f'svg a[data-d="p{written.index}"]').click()
        text = detail.text
        assert f"prompt #{written.index}" in text
        assert written.answer is not None and written.answer.describe() in text
        assert f"{written.confidence:.3f}" in text and f"{written.latency_s:.3f} s" in text
        assert "image_3" in text  # a caption
        # the object tiles (kept once in the page) and the person tiles, decoded: together the
        # mosaic's own width, 9 tiles of 132 px
        parts = detail.find_elements(By.CSS_SELECTOR, ".mosaic img")
        assert [p.get_attribute("class") for p in parts] == ["strip", "person"]
        assert sum(driver.execute_script("return arguments[0].naturalWidth", p) for p in parts) == 9 * 132
        shot = tmp_path / "prompt.png"
        driver.save_screenshot(str(shot))
        spread, colours = _not_blank(shot.read_bytes())
        assert spread > 20 and colours > 200
        # a missed ground-truth event says so and offers the prompts around it
        driver.find_element(By.CSS_SELECTOR, f'svg a[data-d="g{missed}"]').click()
        assert "missed" in detail.text and "prompts within ±5 s" in detail.text
        # a written triplet leads to the prompt that wrote it
        driver.find_element(By.CSS_SELECTOR, 'svg a[data-d="t0"]').click()
        detail.find_element(By.PARTIAL_LINK_TEXT, "the prompt that wrote it").click()
        assert "prompt #" in detail.text and "captions" in detail.text
        urls = requested_urls(driver)
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    assert report.as_uri() in urls  # the log does see the page's requests
    assert remote(urls) == []
    assert errors == []


def test_the_network_watch_can_fail(chromium: Any, tmp_path: Path) -> None:
    """A page that does fetch from the network is caught (so an empty list above means something)."""
    page = tmp_path / "leaky.html"
    page.write_text('<html><body><img src="http://example.invalid/pixel.png"><p>x</p></body></html>')
    with chromium(tmp_path / "profile") as driver:
        requested_urls(driver)
        driver.get(page.as_uri())
        urls = requested_urls(driver)
    assert remote(urls) == ["http://example.invalid/pixel.png"]


@pytest.mark.slow
def test_triplet_table_thumbnails_and_labelled_marks(demo_run: Path, chromium: Any, tmp_path: Path) -> None:
    """The run's triplets in one table, each object named with its picture beside it, and every
    timeline mark labelled with what it is."""
    from selenium.webdriver.common.by import By

    report = build_report(demo_run)
    view = load_run(demo_run)
    with chromium(tmp_path / "profile") as driver:
        requested_urls(driver)  # the browser's own start page, before ours
        driver.get(report.as_uri())
        rows = driver.find_elements(By.CSS_SELECTOR, "table.triplets tr[id^=row-t]")
        assert len(rows) == len(view.triplets) > 0
        first = min(view.triplets, key=lambda m: m.event.t)
        cells = [c.text for c in rows[0].find_elements(By.TAG_NAME, "td")]
        assert cells[2:5] == [first.event.actor, first.event.triplet.action, first.event.triplet.object]
        # every object named in the table has its picture, decoded by the browser
        named = rows[0].find_elements(By.CSS_SELECTOR, "td .obj img.thumb")
        assert named and all(driver.execute_script("return arguments[0].naturalHeight", img) == 24 for img in named)
        legend = driver.find_elements(By.CSS_SELECTOR, ".objects .obj")
        assert [e.text for e in legend] == [f"object_{i}" for i in range(1, 6)]
        # the marks say what they are without a hover
        labels = [e.text for e in driver.find_elements(By.CSS_SELECTOR, "svg text.mlt")]
        assert len(labels) == len(view.triplets)
        assert labels[0].startswith(first.event.triplet.action + " o")
        assert len(driver.find_elements(By.CSS_SELECTOR, "svg text.mlg")) == len(view.ground_truth)
        # a row's time opens the triplet in the detail pane, its objects pictured there too
        rows[0].find_element(By.TAG_NAME, "a").click()
        detail = driver.find_element(By.ID, "detail")
        assert "triplet" in detail.text and first.event.triplet.describe() in detail.text
        assert detail.find_elements(By.CSS_SELECTOR, "img.thumb")
        urls = requested_urls(driver)
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    assert remote(urls) == [] and errors == []


def test_the_chromium_fixture_marks_its_tests(chromium: Any, request: pytest.FixtureRequest) -> None:
    """Using the fixture is what makes a test a browser test (tests/conftest.py): one worker runs them all."""
    assert request.node.get_closest_marker("browser") is not None
    assert request.node.get_closest_marker("xdist_group").args == ("browser",)
