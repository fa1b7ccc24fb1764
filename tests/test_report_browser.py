"""report.html as a reviewer's browser shows it: headless Chromium, offline, every image loaded.

Needs Debian's ``chromium-headless-shell`` (``make chromium`` installs it).  Without it the test
skips saying so; ``EXOTHERM_REQUIRE_CHROMIUM=1`` (set by .ci/run after ``make chromium``) turns
that skip into a failure.  The screenshot is kept as a test artefact in
``$EXOTHERM_TEST_ARTEFACTS`` (default ``build/test-artefacts/``).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from exotherm.experiments.evaluate import evaluate_runs
from exotherm.reports.report import REPORT_FILE, build_report
from fake_runs import make_study

CHROMIUM = "chromium-headless-shell"
ARTEFACTS = Path(os.environ.get("EXOTHERM_TEST_ARTEFACTS", Path(__file__).resolve().parents[1] / "build" /
                                "test-artefacts"))
# After load: every image complete and decoded, every resource the page fetched, written into the DOM.
PROBE = """<script>window.addEventListener('load', () => {
  const imgs = Array.from(document.images);
  const res = performance.getEntriesByType('resource').map(e => e.name);
  const out = {images: imgs.length, loaded: imgs.filter(i => i.complete && i.naturalWidth > 0).length,
               sizes: imgs.map(i => [i.naturalWidth, i.naturalHeight]), resources: res,
               title: document.title, tables: document.querySelectorAll('table').length};
  const pre = document.createElement('pre'); pre.id = 'probe'; pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});</script>"""
OFFLINE = ["--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost", "--proxy-server=127.0.0.1:9",
           "--no-proxy-server-fallback"]


def _chromium() -> str:
    exe = shutil.which(CHROMIUM)
    if exe is None:
        msg = f"{CHROMIUM} is not installed: `make chromium` (apt-get install --no-install-recommends {CHROMIUM})"
        if os.environ.get("EXOTHERM_REQUIRE_CHROMIUM") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return exe


def _run(exe: str, *args: str) -> subprocess.CompletedProcess:
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
           "--user-data-dir=" + str(ARTEFACTS / ".chromium-profile"), *OFFLINE, *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)


@pytest.mark.slow
def test_report_renders_offline_in_headless_chromium(tmp_path):
    exe = _chromium()
    root = make_study(tmp_path / "study")
    evaluate_runs([root], episodes=6, eval_seed=2, progress=False)
    build_report(root, tmp_path / "report", reps=50, progress=False)
    page = tmp_path / "report" / REPORT_FILE
    html = page.read_text(encoding="utf-8")
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", html), "the page refers to the network"
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    got = _probe(exe, html, tmp_path / "report")
    assert got["images"] >= 2 and got["loaded"] == got["images"], got  # Figures 1 and 2, decoded
    assert all(w > 100 and h > 100 for w, h in got["sizes"]), got["sizes"]
    assert got["tables"] >= 2 and got["title"], got
    assert not [r for r in got["resources"] if not r.startswith(("data:", "file:"))], got["resources"]

    shot = ARTEFACTS / "report-screenshot.png"
    shot.unlink(missing_ok=True)
    res = _run(exe, f"--screenshot={shot}", "--window-size=1280,2400", "--virtual-time-budget=10000", page.as_uri())
    assert shot.exists() and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", res.stderr[-500:]
    assert shot.stat().st_size > 20_000  # a rendered page, not a blank one


def _probe(exe: str, html: str, folder: Path) -> dict:
    page = folder / "probe.html"
    page.write_text(html.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    dom = _run(exe, "--dump-dom", "--virtual-time-budget=10000", page.as_uri())
    m = re.search(r'<pre id="probe">(.*?)</pre>', dom.stdout, re.S)
    assert m, f"no probe result (exit {dom.returncode}): {dom.stderr[-500:]}"
    return json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))


@pytest.mark.slow
def test_the_probe_sees_a_broken_image_and_a_network_fetch(tmp_path):
    """The checks above can fail: a corrupt data: image is not loaded, an http image is a network fetch."""
    exe = _chromium()
    got = _probe(exe, "<html><body><img src='data:image/png;base64,iVBORw0KGgoAAAAN'>"
                      "<img src='http://example.invalid/x.png'></body></html>", tmp_path)
    assert got["images"] == 2 and got["loaded"] == 0
    assert [r for r in got["resources"] if r.startswith("http")] == ["http://example.invalid/x.png"]
