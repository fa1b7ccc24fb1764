"""The documentation site (``make docs`` -> site/) as a reader's browser shows it: headless Chromium, offline.

The home page, a tutorial, the results page and an API reference page are opened from the disk
(file://, no server, the network blocked); on each no script error or console error, every image
decoded (the tutorial's and the results' figures), and the page's own content there; screenshots of
the home, tutorial and API pages are kept in ``$EXOTHERM_TEST_ARTEFACTS``.  The search index is the
offline one (inlined as a script, so search works from file://).  ``make test-slow`` builds the site
first; the browser helpers are those of tests/test_report_browser.py (``make chromium``).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from test_report_browser import ARTEFACTS, _chromium, _run

SITE = Path(__file__).resolve().parents[1] / "site"
# Before any page script: collect script errors, failed resources and console.error calls; after load
# (and a second for the theme's scripts) write them, the images and the page's content into the DOM.
EARLY = """<script>window.__errs = [];
window.addEventListener('error', e => window.__errs.push(
  e.message || ('resource: ' + (e.target.outerHTML || '').slice(0, 200))), true);
window.addEventListener('unhandledrejection', e => window.__errs.push('rejection: ' + e.reason));
const __ce = console.error; console.error = (...a) => { window.__errs.push(a.join(' ')); __ce(...a); };</script>"""
LATE = """<script>window.addEventListener('load', () => setTimeout(() => {
  const q = document.querySelector('input.md-search__input');  // search as a reader types it
  if (q) { q.focus(); q.value = 'frontier'; q.dispatchEvent(new Event('focus')); q.dispatchEvent(new Event('input')); }
  setTimeout(() => {
    const imgs = Array.from(document.querySelectorAll('.md-content article img'));
    const out = {errors: window.__errs, images: imgs.length,
                 loaded: imgs.filter(i => i.complete && i.naturalWidth > 0).length,
                 sizes: imgs.map(i => [i.naturalWidth, i.naturalHeight]),
                 resources: performance.getEntriesByType('resource').map(e => e.name),
                 title: document.title, h1: (document.querySelector('.md-content article h1') || {}).textContent || '',
                 api_objects: document.querySelectorAll('.md-content article .doc-object').length,
                 text: document.querySelector('.md-content article').textContent.length,
                 search_results: document.querySelectorAll('.md-search-result__item').length};
    const pre = document.createElement('pre'); pre.id = 'probe'; pre.textContent = JSON.stringify(out);
    document.body.appendChild(pre);
  }, 3000);
}, 1000));</script>"""
PAGES = {"home": "index.html", "tutorial": "tutorials/t1_reactor.html", "api": "reference/oracle/frontier.html",
         "results": "results.html"}


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    if not (SITE / "index.html").is_file():
        pytest.fail(f"{SITE} is not built: `make docs` (make test-slow builds it first)")
    copy = tmp_path_factory.mktemp("site") / "site"
    shutil.copytree(SITE, copy)
    return copy


def probe(exe: str, site: Path, page: str) -> dict:
    src = site / page
    html = src.read_text(encoding="utf-8")
    assert "<head>" in html and "</body>" in html, page
    probe_page = src.with_name("probe-" + src.name)
    probe_page.write_text(html.replace("<head>", "<head>" + EARLY, 1).replace("</body>", LATE + "</body>", 1),
                          encoding="utf-8")
    dom = _run(exe, "--dump-dom", "--virtual-time-budget=15000", probe_page.as_uri())
    m = re.search(r'<pre id="probe">(.*?)</pre>', dom.stdout, re.S)
    assert m, f"{page}: no probe result (exit {dom.returncode}): {dom.stderr[-500:]}"
    return json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&").replace("&lt;", "<")
                      .replace("&gt;", ">"))


def _clean(got: dict, page: str) -> None:
    assert got["errors"] == [], (page, got["errors"])
    assert not [r for r in got["resources"] if not r.startswith(("data:", "file:", "blob:"))], got["resources"]
    assert got["loaded"] == got["images"], (page, got["sizes"])


@pytest.mark.slow
def test_site_pages_render_offline_with_their_figures(site):
    exe = _chromium()
    got = {name: probe(exe, site, page) for name, page in PAGES.items()}
    for name, g in got.items():
        _clean(g, name)
    assert got["home"]["h1"].strip().startswith("exotherm") and got["home"]["text"] > 1000
    assert got["home"]["search_results"] > 0, got["home"]  # the offline search answers from file://
    tut = got["tutorial"]
    assert "The reactor" in tut["h1"] and tut["images"] == 3, tut  # the tutorial's 3 figures, decoded
    assert all(w > 300 and h > 150 for w, h in tut["sizes"]), tut["sizes"]
    assert got["api"]["api_objects"] >= 3 and "frontier" in got["api"]["h1"], got["api"]
    pngs = sorted((site / "results").rglob("*.png"))
    assert got["results"]["images"] == len(pngs) > 10, (got["results"]["images"], len(pngs))

    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    for name in ("home", "tutorial", "api"):
        shot = ARTEFACTS / f"site-{name}.png"
        shot.unlink(missing_ok=True)
        res = _run(exe, f"--screenshot={shot}", "--window-size=1280,1600", "--virtual-time-budget=10000",
                   (site / PAGES[name]).as_uri())
        assert shot.exists() and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", res.stderr[-500:]
        assert shot.stat().st_size > 20_000, name  # a rendered page, not a blank one


@pytest.mark.slow
def test_site_search_index_is_offline_and_covers_the_reference(site):
    index = site / "search" / "search_index.js"
    assert index.is_file(), "the offline plugin's inlined index (search from file://) is missing"
    text = index.read_text(encoding="utf-8")
    for word in ("PIController", "FilteredController", "frontier", "T_hard"):
        assert word in text, word
    shim = site / "assets" / "iframe-worker" / "shim.js"  # the search worker on file://, served locally
    assert shim.is_file() and 'src="assets/iframe-worker/shim.js"' in (site / "index.html").read_text(encoding="utf-8")


@pytest.mark.slow
def test_the_probe_sees_a_script_error_and_a_broken_image(tmp_path):
    """The checks above can fail: a throwing script and an undecodable image are reported."""
    exe = _chromium()
    (tmp_path / "p.html").write_text("<html><head></head><body><div class='md-content'><article><h1>x</h1>"
                                     "<img src='data:image/png;base64,iVBORw0KGgoAAAAN'></article></div>"
                                     "<script>throw new Error('boom')</script></body></html>", encoding="utf-8")
    got = probe(exe, tmp_path, "p.html")
    assert got["images"] == 1 and got["loaded"] == 0
    assert any("boom" in e for e in got["errors"]), got["errors"]


def _hooks():
    import importlib.util

    spec = importlib.util.spec_from_file_location("exotherm_docs_hooks", SITE.parent / "docs" / "scripts" / "hooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_hook_points_checkout_links_at_site_pages():
    """../README.md -> the site's copy; a results folder -> its README page, else its section of results.md."""
    hooks = _hooks()
    md = ("[a](../README.md) [b](results/control/) [c](results/findings/closed-2e6/) [d](model.md#x) "
          "[e](https://x.org/y/) [f](results/not-a-folder/)")
    out = hooks.rewrite(md, "findings.md")
    assert out == ("[a](readme.md) [b](results/control/README.md) [c](results.md#results-findings-closed-2e6) "
                   "[d](model.md#x) [e](https://x.org/y/) [f](results/not-a-folder/)")
    assert hooks.rewrite("[x](../../README.md)", "results/clock/README.md") == "[x](../../readme.md)"
    shown = hooks.folder_figures("results/shield/README.md")
    assert "![figure_training](2e6/figure_training.png)" in shown
    assert hooks.folder_figures("findings.md") == ""
