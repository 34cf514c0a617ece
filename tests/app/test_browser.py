"""report.html in a real browser (headless Chromium): the plots render, and a page on a running
`learn` picks up new evaluations and stops reloading when the run ends.

With MJX_HEXA_DOCS_SCREENSHOTS=DIR the screenshots are also written to DIR (docs/figures)."""

import os
import re
import subprocess
import threading
import time

import numpy as np
import pytest

from mjx_hexa.app import LiveReport, learn, write_report
from mjx_hexa.learning import runlog

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXAMPLES = os.path.join(ROOT, "docs", "examples")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--mute-audio",
         "--no-first-run", "--disable-extensions"]


def dump_dom(chromium, path, budget_ms=500):
    """The DOM after the browser has loaded and laid out the page (within less virtual time than a
    live page's 1 s refresh, so that each dump is one load of the file)."""
    p = subprocess.run([chromium, *FLAGS, f"--virtual-time-budget={budget_ms}", "--dump-dom",
                        "file://" + os.path.abspath(path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "</html>" in p.stdout, p.stderr[-2000:]
    return p.stdout


def screenshot(chromium, path, png, size=(1200, 4200)):
    p = subprocess.run([chromium, *FLAGS, f"--screenshot={png}", f"--window-size={size[0]},{size[1]}",
                        "file://" + os.path.abspath(path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and os.path.exists(png), p.stderr[-2000:]
    from PIL import Image

    return np.asarray(Image.open(png).convert("RGB")).astype(np.int16)


def near(img, rgb, tol=40):
    """Number of pixels within tol of a colour."""
    return int(np.sum(np.all(np.abs(img - np.asarray(rgb)) < tol, axis=-1)))


def figures_in(dom):
    """{figure id: number of SVG drawing elements inside it} of the rendered DOM."""
    out = {}
    for m in re.finditer(r'<figure id="([^"]+)">(.*?)</figure>', dom, re.S):
        out[m.group(1)] = len(re.findall(r"<(?:path|use|text)\b", m.group(2)))
    return out


def figure_markup(dom, fid):
    """The markup inside <figure id=fid> of the rendered DOM."""
    m = re.search(rf'<figure id="{fid}">(.*?)</figure>', dom, re.S)
    assert m, f"no figure {fid}"
    return m.group(1)


def keep_for_docs(img, name):
    """Crop the white space under the page and write it to $MJX_HEXA_DOCS_SCREENSHOTS/name."""
    folder = os.environ.get("MJX_HEXA_DOCS_SCREENSHOTS")
    if not folder:
        return
    from PIL import Image

    rows = np.where(np.any(img < 250, axis=(1, 2)))[0]
    crop = Image.fromarray(img[: rows[-1] + 24].astype(np.uint8))
    crop.quantize(colors=192).save(os.path.join(folder, name), optimize=True)  # a few 100 kB


@pytest.mark.parametrize("example, figures, png", [
    ("learn_fast_run", ("fig-learning-curve", "fig-drawn-shape", "fig-contact-force", "fig-gains-tried"),
     "report_learn.png"),
    ("study_tiny", ("fig-learning-curve", "fig-drawn-shape", "fig-contact-force", "fig-gains-tried"),
     "report_study.png"),
])
def test_report_renders_in_chromium(chromium, copy_of, tmp_path, example, figures, png):
    run = copy_of(os.path.join(EXAMPLES, example))
    page = write_report(run)
    dom = dump_dom(chromium, page)
    drawn = figures_in(dom)
    for fig in figures:
        assert drawn.get(fig, 0) > 30, (fig, drawn)  # axes, ticks, labels and the data
    assert 'id="status">finished' in dom and 'http-equiv="refresh"' not in dom
    img = screenshot(chromium, page, str(tmp_path / png))
    white = np.all(img > 245, axis=-1).mean()
    assert 0.02 < 1 - white, "the page is blank"
    # The series colours of matplotlib's palette are on screen: the plots were drawn, not just the text.
    assert near(img, (31, 119, 180)) > 200  # tab:blue (episodes, first method)
    assert near(img, (214, 39, 40)) > 200  # tab:red (tool path, failures, second method)
    assert near(img, (253, 231, 37), tol=30) > 50  # viridis yellow: the colour bar of the gains
    keep_for_docs(img, png)


def _count(text):
    m = re.search(r'<span id="n-evals">(\d+)</span>', text)
    return int(m.group(1)) if m else -1


def _wait(pred, timeout_s, what):
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        v = pred()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def test_live_view_follows_a_running_learn(chromium, tmp_path, fake_objective, make_fake_config,
                                           monkeypatch):
    out = str(tmp_path / "live")
    page = os.path.join(out, "report.html")
    append = runlog.RunLog.append

    def slow_append(self, record):  # 0.8 s per logged evaluation: a run of ~10 s
        append(self, record)
        time.sleep(0.8)

    monkeypatch.setattr(runlog.RunLog, "append", slow_append)
    cfg = make_fake_config(out)
    budget = cfg["learn"]["budget"]
    errors = []

    def run():
        try:
            learn.learn(cfg, objective=fake_objective(cfg), show_progress="never", echo=None,
                        on_progress=LiveReport(min_interval_s=0.0, refresh_s=1))
        except Exception as e:  # noqa: BLE001 - reported by the test below
            errors.append(e)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    _wait(lambda: os.path.exists(page) and _count(open(page).read()) >= 2, 300, "2 evaluations")
    first = dump_dom(chromium, page)
    n1 = _count(first)
    assert 2 <= n1 < budget, n1
    assert '<meta http-equiv="refresh" content="1">' in first and "running; this page reloads" in first
    _wait(lambda: _count(open(page).read()) > n1, 120, "a new evaluation")
    second = dump_dom(chromium, page)
    assert _count(second) > n1 and 'http-equiv="refresh"' in second
    # The learning curve is redrawn with the new evaluation, and drawn in full: axes, ticks, the
    # curve (its element count moves with the ticks matplotlib picks, 60-75 here; a figure that
    # failed to render has none).
    assert figure_markup(second, "fig-learning-curve") != figure_markup(first, "fig-learning-curve")
    assert figures_in(second)["fig-learning-curve"] >= 20
    th.join(timeout=300)
    assert not th.is_alive() and not errors, errors
    last = dump_dom(chromium, page)
    assert _count(last) == budget
    assert 'http-equiv="refresh"' not in last and 'id="status">finished' in last
