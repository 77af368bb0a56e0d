"""The HTML report in a real browser: Debian's headless Chromium renders the example
sweep's report and a randomized sweep's, at 1,280 px.

Every image must load (``naturalWidth > 0``), nothing may overflow the page width
(``document.documentElement.scrollWidth <= 1280``: wide tables scroll in their own box)
and the page must log no error. The checks run as a script injected into a copy of the
report (the report itself holds no script) that writes its findings into the DOM, which
``chromium --headless --dump-dom`` prints: no browser driver needed. Screenshots are
written beside the copies (``DESIM_SCREENSHOTS=DIR`` keeps them) for a person to look at.
.ci/run installs Chromium; without it these tests are skipped, saying why.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from analysis.report import write_report
from scenarios.loader import read_source
from scenarios.runner import run_sweep

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
WIDTH = 1280

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        CHROMIUM is None,
        reason="no chromium on PATH (Debian: apt-get install -y chromium; .ci/run does)",
    ),
]

# Runs in the page: records errors from the first moment, then checks after load.
_PROBE = """
<script>
window.__errors = [];
window.addEventListener('error', e => window.__errors.push(
  String(e.message || (e.target && (e.target.src || e.target.tagName)))), true);
const _err = console.error;
console.error = (...a) => { window.__errors.push(a.join(' ')); _err(...a); };
window.addEventListener('load', () => {
  const imgs = [...document.images];
  const out = {
    images: imgs.length,
    broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0)).length,
    scrollWidth: document.documentElement.scrollWidth,
    wide: [...document.querySelectorAll('body *')]
      .filter(e => e.getBoundingClientRect().right > window.innerWidth + 0.5
                   && !e.closest('.scroll'))
      .map(e => e.tagName).slice(0, 5),
    errors: window.__errors,
  };
  const pre = document.createElement('pre');
  pre.id = '__probe';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>
"""
_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
]


def _chromium(url: str, *args: str) -> subprocess.CompletedProcess[str]:
    assert CHROMIUM is not None
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [CHROMIUM, *_FLAGS, f"--user-data-dir={profile}", *args, url],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )


def check_in_browser(report: Path, shots: Path) -> dict:
    """The probe's findings for ``report`` at 1,280 px, and its screenshot in ``shots``."""
    html = report.read_text(encoding="utf-8")
    assert "<script" not in html  # the report itself runs nothing
    probed = shots / f"{report.stem}.probe.html"
    probed.write_text(html.replace("<head>", "<head>" + _PROBE, 1), encoding="utf-8")
    url = probed.as_uri()
    dom = _chromium(url, f"--window-size={WIDTH},900", "--virtual-time-budget=10000",
                    "--dump-dom")  # fmt: skip
    found = re.search(r'<pre id="__probe">(.*?)</pre>', dom.stdout, re.S)
    assert found is not None, dom.stderr[-2000:]
    result = json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    shot = _chromium(report.as_uri(), f"--window-size={WIDTH},3000",
                     f"--screenshot={shots / (report.stem + '.png')}")  # fmt: skip
    assert shot.returncode == 0, shot.stderr[-2000:]
    return result


@pytest.fixture(scope="module")
def shots(tmp_path_factory) -> Path:
    keep = os.environ.get("DESIM_SCREENSHOTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        return Path(keep)
    return tmp_path_factory.mktemp("screenshots")


def _assert_renders(result: dict) -> None:
    assert result["images"] >= 2
    assert result["broken"] == 0, result
    assert result["scrollWidth"] <= WIDTH, result
    assert result["wide"] == [], result
    assert result["errors"] == [], result


def test_the_example_sweeps_report_renders_at_1280_px(tmp_path: Path, shots: Path) -> None:
    """examples/noise-loss.toml, one replication a point (18 runs: every factor level)."""
    data, _ = read_source(str(ROOT / "examples" / "noise-loss.toml"))
    data["replications"] = 1
    run_sweep(data, tmp_path / "nl", workers=0, progress=False)
    report = write_report(tmp_path / "nl", tmp_path / "noise-loss.html")
    _assert_renders(check_in_browser(report, shots))


def test_a_randomized_sweeps_report_renders_at_1280_px(tmp_path: Path, shots: Path) -> None:
    """The first 64 runs of corridor-swarm, shortened: drawn factors in bins of 30."""
    run_sweep("corridor-swarm", tmp_path / "cs", workers=0, progress=False, limit=64,
              overrides=["timing.duration=15"])  # fmt: skip
    report = write_report(tmp_path / "cs", tmp_path / "corridor-swarm.html")
    text = report.read_text(encoding="utf-8")
    assert "bin edges" in text  # the drawn factors are binned, not one run a point
    _assert_renders(check_in_browser(report, shots))


def test_the_probe_sees_a_broken_image_and_a_page_too_wide(tmp_path: Path) -> None:
    """The checks can fail: a negative control."""
    page = tmp_path / "bad.html"
    page.write_text(
        '<!DOCTYPE html><html><head><title>x</title></head><body><img src="data:'
        'image/png;base64,AAAA"><div style="width:2000px">wide</div></body></html>'
    )
    result = check_in_browser(page, tmp_path)
    assert result["broken"] == 1 and result["scrollWidth"] > WIDTH
    assert result["wide"] == ["DIV"] and result["errors"]
