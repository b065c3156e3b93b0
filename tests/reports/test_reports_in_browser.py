"""The HTML reports in a real browser (headless Chromium): every image decodes, every video
reaches a playable state and plays, the page logs no errors. Passes on the demo report (one
self-contained page) and the diagnosis report; fails on a page with a missing image or an
unplayable video."""
from __future__ import annotations

import base64
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from browser import check_page, chromium, problems

SANDSWIM = str(Path(sys.executable).with_name("sandswim"))
pytestmark = pytest.mark.skipif(
    chromium() is None, reason="the browser test of the HTML reports needs headless Chromium: "
                               "install the Debian package `chromium` (.ci/apt-deps)")


def _png(path: Path) -> Path:
    import cv2

    img = np.zeros((40, 60, 3), np.uint8)
    img[10:30, 20:40] = (0, 200, 255)
    cv2.imwrite(str(path), img)
    return path


def _webm(path: Path) -> Path:
    from sandswim_ros.reports.page import write_webm

    frames = [np.full((48, 64, 3), 20 * k, np.uint8) for k in range(12)]
    write_webm(path, frames, 12)
    return path


def _page(tmp_path: Path, body: str) -> Path:
    page = tmp_path / "page.html"
    page.write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>t</title></head>"
                    f"<body>{body}</body></html>")
    return page


def test_good_page_passes_broken_pages_fail(tmp_path):
    from sandswim_ros.reports.page import img_tag, video_tag

    good = img_tag(_png(tmp_path / "a.png"), "a") + video_tag(_webm(tmp_path / "v.webm"), "v")
    assert problems(check_page(_page(tmp_path, good))) == []

    missing = good + '<img src="no-such-plot.png" alt="missing">'
    found = problems(check_page(_page(tmp_path, missing)))
    assert any("img" in p for p in found), found

    garbage = base64.b64encode(b"\x1aE\xdf\xa3 not a webm at all" * 50).decode()
    broken = good + f'<video controls src="data:video/webm;base64,{garbage}"></video>'
    found = problems(check_page(_page(tmp_path, broken)))
    assert any(p.startswith("video") for p in found), found

    mp4v = tmp_path / "overlay.mp4"                 # OpenCV's default mp4v: browsers do not play it
    import cv2

    w = cv2.VideoWriter(str(mp4v), cv2.VideoWriter_fourcc(*"mp4v"), 12, (64, 48))
    for k in range(12):
        w.write(np.full((48, 64, 3), 20 * k, np.uint8))
    w.release()
    found = problems(check_page(_page(tmp_path, good + video_tag(mp4v, "mp4v"))))
    assert any(p.startswith("video") for p in found), found

    error = good + "<script>console.error('boom')</script>"
    assert any("boom" in p for p in problems(check_page(_page(tmp_path, error))))


@pytest.mark.ros
@pytest.mark.slow
def test_demo_report_shows_the_mission_and_plays(tmp_path, ros_env):
    out = tmp_path / "demo"
    r = subprocess.run([SANDSWIM, "demo", "--out", str(out), "--frequency", "0.5,1", "--cycles",
                        "1", "--quiet", "--hil-duration", "4", "--diagnosis-frequency",
                        "0.75,1.25", "--diagnosis-cycles", "2"],
                       env=ros_env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    page = (out / "report.html").read_text()
    for part in ("1. Frequency sweep", "2. Hardware in the loop", "3. Sim-to-real diagnosis"):
        assert part in page
    # self-contained: every image and video is embedded
    assert 'src="data:' in page and not __import__("re").search(r'src="(?!data:)', page)
    # the concealed effect is named after the diagnosis, which found it
    diag = page.split("3. Sim-to-real diagnosis")[1]
    assert diag.index("servo_speed_limit") > diag.index("Diagnosis:")
    assert "the diagnosis is correct" in diag
    result = check_page(out / "report.html")
    kinds = [it["kind"] for it in result["items"]]
    assert kinds.count("img") >= 4 + 1 and kinds.count("video") == 2
    assert problems(result) == []
    # the diagnosis report of the same run (images beside it, by file name)
    dx = check_page(out / "diagnosis" / "report.html")
    assert dx["items"] and problems(dx) == []
