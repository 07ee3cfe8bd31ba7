"""Headless Chromium for the report tests: what the rendered page loaded, and a screenshot.

The page is opened inside an ``<iframe>`` of a small check page written beside it; the check page's
script reads the rendered report (``--allow-file-access-from-files`` makes the two ``file://``
pages one origin) and writes its findings as JSON into its own DOM, which ``--dump-dom`` prints.
The report itself is not changed. Debian's ``chromium`` package (``.ci/run`` installs it); the
tests skip without it, except under CI (``CI`` set), where they fail.
"""
from __future__ import annotations

import json
import os
import pathlib
import re
import shutil
import subprocess

import pytest

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--hide-scrollbars", "--allow-file-access-from-files"]

CHECK_PAGE = """<!DOCTYPE html><html><head><meta charset="utf-8"></head><body>
<pre id="checks">pending</pre>
<iframe id="page" src="REPORT" style="width: 1280px; height: 4000px; border: 0"></iframe>
<script>
const frame = document.getElementById("page");
frame.addEventListener("load", () => {
  const d = frame.contentDocument, w = frame.contentWindow;
  const urls = [];
  for (const el of d.querySelectorAll("[src], link[href], object[data]")) urls.push(el.src || el.href || el.data);
  for (const el of d.querySelectorAll("*")) {
    for (const m of getComputedStyle(el).backgroundImage.matchAll(/url\\("?([^")]*)"?\\)/g)) urls.push(m[1]);
  }
  for (const e of w.performance.getEntriesByType("resource")) urls.push(e.name);
  document.getElementById("checks").textContent = JSON.stringify({
    base: new URL(".", d.URL).href,
    title: d.title,
    heading: (d.getElementById("title") || {}).textContent,
    scripts: d.scripts.length,
    pwned: w.__pwned === undefined ? null : w.__pwned,
    images: [...d.images].map(i => ({src: i.getAttribute("src").slice(0, 60), url: i.src.slice(0, 200),
                                     complete: i.complete, naturalWidth: i.naturalWidth})),
    urls: urls.map(u => u.slice(0, 200)),
  });
});
</script></body></html>
"""


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed; CI must run the browser checks (.ci/run installs it)")
        pytest.skip("chromium is not installed (Debian: apt-get install chromium): the browser checks need it")
    return exe


def _run(args, timeout=180) -> str:
    out = subprocess.run([chromium(), *FLAGS, *args], capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def page_checks(report: pathlib.Path) -> dict:
    """What the rendered ``report`` loaded (see ``CHECK_PAGE``), plus ``outside``: URLs not in its folder."""
    report = pathlib.Path(report).resolve()
    check = report.parent / ".report-check.html"
    check.write_text(CHECK_PAGE.replace("REPORT", report.name), encoding="utf-8")
    try:
        dom = _run(["--virtual-time-budget=20000", "--dump-dom", check.as_uri()])
    finally:
        check.unlink()
    m = re.search(r'<pre id="checks">(.*?)</pre>', dom, re.S)
    assert m and m.group(1) != "pending", f"the check page did not run: {dom[:500]}"
    import html
    result = json.loads(html.unescape(m.group(1)))
    base = report.parent.as_uri() + "/"
    outside = (u for u in result["urls"] if not (u.startswith("data:") or u.startswith(base)))
    result["outside"] = list(dict.fromkeys(outside))  # once each, in the order met
    return result


def screenshot(report: pathlib.Path, png: pathlib.Path, height: int = 3000) -> pathlib.Path:
    """A ``1280 x height`` screenshot of the page; copied into ``$TORCHRETARGET_REPORT_SHOTS`` when set."""
    _run([f"--window-size=1280,{height}", "--virtual-time-budget=10000", f"--screenshot={png}",
          pathlib.Path(report).resolve().as_uri()])
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    keep = os.environ.get("TORCHRETARGET_REPORT_SHOTS")
    if keep:
        pathlib.Path(keep).mkdir(parents=True, exist_ok=True)
        shutil.copy(png, pathlib.Path(keep) / png.name)
    return png
