"""The viewer's list over a large folder: 2,000 episode files (copies of a few real-sized test episodes, so their
summaries are what the index reads), in one run:

- the first index build (every file's MCAP summary read once), as ``rmdata view`` does before it serves;
- the list page after it: ``/``, its script and ``/api/episodes`` over HTTP (each listing walks the folder and
  re-reads only changed files), and, with Debian's chromium, the page in a headless browser until the table and the
  counts are drawn.

Target: the list page in under a second after the first build.

    .venv/bin/python benchmarks/bench_view.py [--episodes 2000]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import threading
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    import httpx

    from rmdata.format import store
    from rmdata.testing.episodes import make_test_episode
    from rmdata.view.server import make_server

    with tempfile.TemporaryDirectory(prefix="rmdata-bench-view-") as tmp:
        root = Path(tmp) / "data"
        seeds = [store.write_episode(Path(tmp) / "src", make_test_episode(
            6, episode_id=f"ep_{i + 1:06d}", tag=f"v{i}", image_format="jpeg", image_size=(256, 256),
            noise_images=True)) for i in range(4)]
        root.mkdir()
        for i in range(args.episodes):
            shutil.copy(seeds[i % len(seeds)], root / f"ep_{i + 1:06d}.mcap")
        size_mb = sum(p.stat().st_size for p in root.iterdir()) / 1e6
        t = time.perf_counter()
        server = make_server(root, port=0)  # builds the index
        build_s = time.perf_counter() - t
        threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
        base = f"http://127.0.0.1:{server.server_address[1]}"
        times = []
        with httpx.Client() as c:
            for _ in range(args.repeats):
                t = time.perf_counter()
                for path in ("/", "/static/view.js", "/static/view.css"):
                    c.get(base + path).raise_for_status()
                rows = c.get(base + "/api/episodes").json()["rows"]
                times.append(time.perf_counter() - t)
        assert len(rows) == args.episodes, len(rows)
        browser_s = _browser(base, args.repeats)
        server.shutdown()
        server.server_close()
    print(f"{args.episodes} episode files ({size_mb:.0f} MB)")
    print(f"first index build            {build_s:6.3f} s")
    print(f"list page over HTTP after it {statistics.median(times):6.3f} s (median of {args.repeats}; target < 1 s)")
    if browser_s is not None:
        print(f"list page drawn in chromium  {browser_s:6.3f} s (median; table and counts on screen)")


def _browser(base: str, repeats: int) -> float | None:
    """Median seconds from navigation to the table drawn, in headless chromium; None without chromium."""
    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        print("(no chromium here: the browser timing is left out)")
        return None
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        opts.add_argument(a)
    b = webdriver.Chrome(options=opts, service=Service(shutil.which("chromedriver")))
    try:
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            b.get(base + "/")
            WebDriverWait(b, 60).until(lambda d: "shown" in d.find_element(By.ID, "counts").text)
            times.append(time.perf_counter() - t)
        return statistics.median(times)
    finally:
        b.quit()


if __name__ == "__main__":
    main()
