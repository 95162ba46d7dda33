"""``rmdata view``: the index, the server's routes and its refusals, and the pages in a real headless browser
(Debian's chromium driven by Selenium) over episodes collected here in the real ManiSkill3 simulator."""

from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path

import httpx
import numpy as np
import pytest

from rmdata.format import store
from rmdata.view.index import EpisodeIndex
from rmdata.view.overlay import box_corners, project
from rmdata.view.server import make_server

pytestmark = pytest.mark.sim  # every test reads the episodes collected in the real simulator below


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Three stack_cube episodes (the scripted teacher erring now and then, so the annotator hints), a corrupt
    file, a hidden partial, a symlink to a file outside the folder, and a failed/ copy."""
    from rmdata.collect.collector import run_collect
    from rmdata.collect.config import CollectConfig

    root = tmp_path_factory.mktemp("view")
    out = root / "data"
    run_collect(CollectConfig(task="stack_cube", episodes=3, out=out, teacher_noise=0.5, seed=3, progress=False))
    files = store.episode_files(out)
    assert len(files) == 3
    (out / "failed").mkdir()
    shutil.copy(files[0], out / "failed" / "ep_000101.mcap")
    (out / "ep_000099.mcap").write_bytes(files[0].read_bytes()[:5000])  # cut short: an error row
    (out / ".ep_000100.mcap.partial").write_bytes(b"partial")
    outside = root / "secret.mcap"
    shutil.copy(files[1], outside)
    (out / "link_out.mcap").symlink_to(Path("..") / outside.name)
    (out / "link_in.mcap").symlink_to(files[1].name)
    return out


@pytest.fixture(scope="module")
def server(dataset):
    srv = make_server(dataset, port=0)
    t = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}", srv
    srv.shutdown()
    srv.server_close()


def test_the_index_lists_the_folder_and_rereads_only_what_changed(dataset, tmp_path):
    shutil.copytree(dataset, tmp_path / "d", symlinks=True)
    index = EpisodeIndex(tmp_path / "d")
    rows = index.refresh()
    keys = [r.key for r in rows]
    assert keys == sorted(keys) and "link_out.mcap" not in keys and not any(k.startswith(".") for k in keys)
    assert {"ep_000001.mcap", "ep_000099.mcap", "failed/ep_000101.mcap", "link_in.mcap"} <= set(keys)
    bad = next(r for r in rows if r.key == "ep_000099.mcap")
    assert bad.error and not bad.task
    good = [r for r in rows if not r.error]
    assert all(r.task == "stack_cube" and r.teacher == "scripted" and r.rounds >= 1 for r in good)
    hints = {r.key: r.hints for r in good}
    for r in good:
        if not r.key.startswith("link"):
            ep = store.load_episode(tmp_path / "d" / r.key)
            assert hints[r.key] == sum(x.hint is not None for x in ep.rounds)
    reads = index.reads
    index.refresh()
    assert index.reads == reads  # nothing changed: nothing read
    (tmp_path / "d" / "ep_000002.mcap").unlink()
    shutil.copy(tmp_path / "d" / "ep_000001.mcap", tmp_path / "d" / "ep_000007.mcap")
    keys2 = [r.key for r in index.refresh()]
    assert index.reads == reads + 1 and "ep_000007.mcap" in keys2 and "ep_000002.mcap" not in keys2


@pytest.mark.proc
def test_the_api_and_its_refusals(server, dataset):
    base, _ = server
    listing = httpx.get(f"{base}/api/episodes").json()
    assert listing["errors"] == 1 and listing["total"] == len(listing["rows"])
    ep = httpx.get(f"{base}/api/episode", params={"f": "ep_000001.mcap"}).json()
    want = store.load_episode(dataset / "ep_000001.mcap")
    assert [r["user_text"] for r in ep["rounds"]] == [r.user_text for r in want.rounds]
    assert [m["text"] for m in ep["folded"]] == [m.text for m in want.folded]
    assert ep["prev"] is None and ep["next"] == "ep_000002.mcap"
    frame = httpx.get(f"{base}/frame", params={"f": "ep_000001.mcap", "r": 0})
    assert frame.status_code == 200 and frame.headers["content-type"] == "image/jpeg"
    assert frame.content[:2] == b"\xff\xd8"
    assert httpx.get(f"{base}/api/episode", params={"f": "ep_000099.mcap"}).status_code == 422
    secret = (dataset.parent / "secret.mcap").resolve()
    for path in ("/api/episode?f=../secret.mcap", "/api/episode?f=%2e%2e/secret.mcap",
                 "/api/episode?f=%2e%2e%2fsecret.mcap", f"/api/episode?f={secret}", "/api/episode?f=link_out.mcap",
                 "/frame?f=link_out.mcap&r=0", "/frame?f=../secret.mcap&r=0", "/episode?f=../secret.mcap",
                 "/static/../../pyproject.toml", "/static/%2e%2e/server.py", "/static/view.py", "/etc/passwd",
                 "/frame?f=ep_000001.mcap&r=99", "/frame?f=ep_000001.mcap&r=x"):
        r = httpx.get(base + path)
        assert r.status_code == 404, (path, r.status_code)
    assert httpx.get(f"{base}/api/episode", params={"f": "link_in.mcap"}).status_code == 200  # inside: served
    assert httpx.post(f"{base}/api/episodes").status_code == 501


def test_the_overlay_projects_parts_into_the_frame(dataset):
    ep = store.load_episode(dataset / "ep_000001.mcap")
    r = ep.rounds[0]
    assert r.image.intrinsic is not None
    for part in r.scene.parts:
        uv = project(r.image, box_corners(part.center, part.size, (part.longitudinal, part.binormal, part.normal)))
        assert np.all((uv >= 0) & (uv < [r.image.width, r.image.height])), part.name  # the cubes are in view


# ------------------------------------------------------------------------------------------------ the browser
@pytest.fixture(scope="module")
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    assert chromium and driver, "the viewer's browser test needs Debian's chromium and chromium-driver " \
                                "(scripts/setup.sh installs them)"
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,1000"):
        opts.add_argument(a)
    b = webdriver.Chrome(options=opts, service=Service(driver))
    b.set_page_load_timeout(60)
    yield b
    b.quit()


@pytest.mark.browser
@pytest.mark.proc
def test_the_pages_in_a_headless_browser(server, dataset, browser, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.select import Select
    from selenium.webdriver.support.ui import WebDriverWait

    base, _ = server
    wait = WebDriverWait(browser, 30)
    browser.get(base + "/")
    wait.until(lambda b: "shown" in b.find_element(By.ID, "counts").text)
    rows = browser.find_elements(By.CSS_SELECTOR, "#rows tr")
    assert len(rows) == 6 and len(browser.find_elements(By.CSS_SELECTOR, "#rows tr.error")) == 1
    Select(browser.find_element(By.ID, "f-success")).select_by_value("yes")
    Select(browser.find_element(By.ID, "f-hints")).select_by_value("yes")
    shown = browser.find_elements(By.CSS_SELECTOR, "#rows tr")
    listing = store.load_episode
    want = [k for k in ("ep_000001.mcap", "ep_000002.mcap", "ep_000003.mcap", "failed/ep_000101.mcap",
                        "link_in.mcap")
            if (e := listing(dataset / k)).meta.success and any(r.hint for r in e.rounds)]
    assert sorted(tr.get_attribute("data-key") for tr in shown) == sorted(want)
    assert want, "the collected episodes should include one with hints"
    key = want[0]
    ep = listing(dataset / key)
    shown[[tr.get_attribute("data-key") for tr in shown].index(key)].find_element(By.TAG_NAME, "a").click()
    wait.until(lambda b: b.find_element(By.ID, "round-label").text.startswith("round 1 /"))
    body = browser.find_element(By.TAG_NAME, "body")
    steps = min(2, len(ep.rounds) - 1)
    for _ in range(steps):
        body.send_keys(Keys.ARROW_RIGHT)
    n = len(ep.rounds)
    wait.until(lambda b: b.find_element(By.ID, "round-label").text == f"round {steps + 1} / {n}")
    r = ep.rounds[steps]
    assert browser.find_element(By.ID, "user-text").text.strip() == r.user_text.strip()
    browser.find_element(By.ID, "answer-line").click()  # unfold the reasoning
    assert browser.find_element(By.ID, "assistant-text").text.strip() == r.assistant_text.strip()
    want_action = "did not parse" if r.action is None else f"position [{r.action.position[0]:.3f}"
    assert want_action in browser.find_element(By.ID, "action").text
    wait.until(lambda b: b.execute_script("const i = document.getElementById('frame');"
                                          " return i.complete && i.naturalWidth > 0"))
    assert browser.execute_script("return document.getElementById('frame').naturalWidth") >= 512
    body.send_keys("f")  # the folded (training) dialogue
    wait.until(lambda b: "folded" in b.find_element(By.ID, "dialogue-kind").text)
    texts = [e.text.strip() for e in browser.find_elements(By.CSS_SELECTOR, "#dialogue .msg pre")]
    assert texts == [m.text.strip() for m in ep.folded]
    artefacts = Path(os.environ.get("RMDATA_TEST_ARTIFACTS", tmp_path))
    artefacts.mkdir(parents=True, exist_ok=True)
    shot = artefacts / "viewer_episode.png"
    browser.save_screenshot(str(shot))
    assert shot.stat().st_size > 10_000
    print(f"screenshot: {shot}")
    body.send_keys("j")  # the next episode in the list's order
    _, nxt = server[1].viewer.index.neighbours(key)
    if nxt:
        wait.until(lambda b: key not in b.current_url)
        assert browser.find_element(By.ID, "title").text.startswith(listing(dataset / nxt).meta.episode_id) or \
            browser.find_element(By.ID, "error").text
