"""Load an HTML report in headless Chromium and check it as a reader's browser would.

A copy of the page gets a small checking script (first in <head>): it records page errors
(script errors, resources that fail to load, console.error), waits until every <img> has
decoded (``img.decode()``) and every <video> has reached a playable state and played (its
``currentTime`` advanced), then writes the findings as JSON into the DOM, which Chromium
prints (``--dump-dom``). Chromium is the Debian package ``chromium`` (.ci/apt-deps).
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

CHECK = r"""<script>
(function () {
  const errors = [];
  window.addEventListener("error", e => {
    const t = e.target;
    errors.push(t && t !== window ? `failed to load <${t.tagName.toLowerCase()}> ${(t.currentSrc || t.src || "").slice(0, 60)}`
                                  : `script error: ${e.message}`);
  }, true);
  const origError = console.error;
  console.error = function (...a) { errors.push("console.error: " + a.join(" ")); origError.apply(console, a); };
  function done(result) {
    const pre = document.createElement("pre");
    pre.id = "sandswim-browser-check";
    pre.textContent = "SANDSWIM" + "_CHECK" + JSON.stringify(result) + "SANDSWIM" + "_END";
    document.body.appendChild(pre);
  }
  function checkImage(img, i) {
    return img.decode().then(() => ({kind: "img", i, ok: img.naturalWidth > 0, w: img.naturalWidth}),
                             err => ({kind: "img", i, ok: false, why: String(err)}));
  }
  function checkVideo(v, i) {
    return new Promise(resolve => {
      const fail = why => resolve({kind: "video", i, ok: false, why, state: v.readyState});
      const timer = setTimeout(() => fail("no playable state or no progress in time"), 8000);
      v.addEventListener("error", () => { clearTimeout(timer); fail("media error " + (v.error && v.error.code)); });
      const played = () => {
        const t0 = v.currentTime;
        const poll = setInterval(() => {
          if (v.currentTime > t0) {
            clearInterval(poll); clearTimeout(timer);
            resolve({kind: "video", i, ok: true, state: v.readyState, duration: v.duration, w: v.videoWidth});
          }
        }, 50);
      };
      v.muted = true;
      const go = () => v.play().then(played, err => { clearTimeout(timer); fail("play() refused: " + err); });
      if (v.readyState >= 3) go(); else v.addEventListener("canplay", go, {once: true});
      v.load();
    });
  }
  window.addEventListener("load", () => {
    const imgs = Array.from(document.images).map(checkImage);
    const vids = Array.from(document.querySelectorAll("video")).map(checkVideo);
    Promise.all(imgs.concat(vids)).then(items => done({items, errors}));
  });
})();
</script>"""


def chromium() -> str | None:
    """The Chromium executable, or None (install the Debian package ``chromium``)."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def check_page(page: Path, timeout_s: float = 90.0) -> dict:
    """Load ``page`` (a copy with the checking script, beside it) and return the findings:
    ``{"items": [{"kind", "i", "ok", ...}], "errors": [...]}``."""
    exe = chromium()
    if exe is None:
        raise RuntimeError("chromium is not installed")
    page = Path(page)
    probe = page.with_name(page.stem + ".browser-check.html")
    text = page.read_text()
    head = re.search(r"<head[^>]*>", text, re.I)
    at = head.end() if head else 0
    probe.write_text(text[:at] + CHECK + text[at:])
    try:
        r = subprocess.run([exe, "--headless=new", "--no-sandbox", "--disable-gpu",
                            "--autoplay-policy=no-user-gesture-required", "--mute-audio",
                            "--no-first-run", "--disable-extensions",
                            "--virtual-time-budget=30000", "--dump-dom", probe.resolve().as_uri()],
                           capture_output=True, text=True, timeout=timeout_s)
    finally:
        probe.unlink(missing_ok=True)
    m = re.search(r"SANDSWIM_CHECK(.*?)SANDSWIM_END", r.stdout, re.S)
    if not m:
        raise RuntimeError(f"the page never finished its checks; chromium said: {r.stderr[-800:]}")
    import html as _html

    return json.loads(_html.unescape(m.group(1)))


def problems(result: dict) -> list[str]:
    """Every failed image or video and every page error, as lines (empty: the page is fine)."""
    out = [f"{it['kind']} #{it['i']}: {it.get('why', 'did not decode')}"
           for it in result["items"] if not it["ok"]]
    return out + list(result["errors"])
