"""``ftoc study run --dashboard``: Dask's own dashboard, opened in headless Chromium while a
study runs (a real study on a real LocalCluster; the page's screenshot is checked to be the
drawn dashboard, not an empty shell), then the study stopped with SIGTERM.  Set
``FTOC_SCREENSHOTS=DIR`` to keep the screenshot (DIR/dashboard.png) and look at it."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed", reason="the studies extra: pip install -e '.[studies]'")
pytest.importorskip("bokeh", reason="the studies extra: pip install -e '.[studies]'")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _browser  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"

# long enough to be running while the page is looked at (it is stopped then)
STUDY = """
[study]
name = "dashboard"
base = "paper_reproduction"
[set]
"sim.duration" = 20.0
"sim.log_every" = 1000
[random]
samples = 60
seed = 1
"plant.robot.payload" = {dist = "uniform", low = 0.0, high = 1.5}
"""

# the status page is drawn: bokeh's document is loaded and its plots' canvases exist (bokeh
# draws inside shadow roots: the walk goes into them; the plots' titles are drawn on the
# canvases, so the screenshot's pixels are checked too)
READY = """(function () {
  function walk(root, acc) {
    acc.canvases += root.querySelectorAll('canvas').length;
    for (const el of root.querySelectorAll('*')) {
      if (el.shadowRoot) walk(el.shadowRoot, acc);
    }
    return acc;
  }
  if (window.Bokeh === undefined || Bokeh.documents.length === 0) return false;
  return walk(document, {canvases: 0}).canvases >= 4;
})()"""


def _wait_for(path: Path, pattern: str, proc, timeout: float) -> re.Match:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        text = path.read_text(errors="replace") if path.exists() else ""
        m = re.search(pattern, text)
        if m:
            return m
        if proc.poll() is not None:
            pytest.fail(f"the study ended (exit {proc.returncode}) before {pattern!r}:\n"
                        f"{text[-3000:]}")
        time.sleep(0.2)
    pytest.fail(f"no {pattern!r} within {timeout} s:\n{text[-3000:]}")


def test_dashboard_of_a_running_study_in_headless_chromium(tmp_path):
    if _browser.find_chromium() is None:
        pytest.skip("chromium is not installed (.ci/run installs Debian's chromium package)")
    study = tmp_path / "dash.toml"
    study.write_text(STUDY)
    err = tmp_path / "stderr.txt"
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    with open(err, "wb") as f:
        proc = subprocess.Popen([sys.executable, "-m", "ftoc.cli", "study", "run", str(study),
                                 "--out", str(tmp_path / "out"), "--workers", "1",
                                 "--dashboard", "127.0.0.1:0", "--quiet"],
                                env=env, stdout=subprocess.DEVNULL, stderr=f,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        url = _wait_for(err, r"dashboard: (http://127\.0\.0\.1:\d+/status)", proc, 120).group(1)
        _wait_for(err, r"\[study\] \d+/60 done", proc, 180)  # points are running
        shot = tmp_path / "dashboard.png"
        info = _browser.screenshot(url, shot, READY, timeout=120)
        running = proc.poll() is None
        if os.environ.get("FTOC_SCREENSHOTS"):  # to look at it: a folder to copy it to
            keep = Path(os.environ["FTOC_SCREENSHOTS"])
            keep.mkdir(parents=True, exist_ok=True)
            (keep / "dashboard.png").write_bytes(shot.read_bytes())
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
            raise
    assert running, "the study had ended before the screenshot"
    assert info["title"] == "Dask: Status" and info["ready"] is True
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)[..., :3]
    assert img.shape[:2] == (900, 1280)
    # a drawn dashboard, not the navigation bar over an empty page: the plots' area (below
    # the bar) has many colours and a good share of non-background pixels
    body = (img[60:] * 255).round().astype(np.uint8).reshape(-1, 3)
    background = np.all(body >= 245, axis=1)
    colours = len(np.unique(body, axis=0))
    assert colours > 100 and (~background).mean() > 0.05, (colours, (~background).mean())
    # the study stopped as SIGTERM asks: status 143, the finished points kept
    text = err.read_text(errors="replace")
    assert code == 128 + signal.SIGTERM, text[-2000:]
    assert "finished points are stored" in text
