"""Load an HTML report in headless Chromium and check it as a reader's browser would.

Chromium runs headless and is driven over its DevTools protocol (``--remote-debugging-pipe``:
JSON messages on two pipes, no extra library): it loads the page, records page errors (script
exceptions, console errors, resources that fail to load), then a script in the page waits until
every <img> has decoded (``img.decode()``) and every <video> has reached a playable state and
played (its ``currentTime`` advanced). Chromium is the Debian package ``chromium``
(.ci/apt-deps).
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

#: Evaluated in the loaded page (awaited): every image decodes, every video plays.
CHECK = r"""
(async () => {
  function checkImage(img, i) {
    return img.decode().then(() => ({kind: "img", i, ok: img.naturalWidth > 0, w: img.naturalWidth}),
                             err => ({kind: "img", i, ok: false, why: String(err)}));
  }
  function checkVideo(v, i) {
    return new Promise(resolve => {
      const fail = why => resolve({kind: "video", i, ok: false, why, state: v.readyState});
      const timer = setTimeout(() => fail("no playable state or no progress in 10 s"), 10000);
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
      if (v.readyState >= 3) go(); else { v.addEventListener("canplay", go, {once: true}); v.load(); }
    });
  }
  const items = await Promise.all(Array.from(document.images).map(checkImage)
      .concat(Array.from(document.querySelectorAll("video")).map(checkVideo)));
  return JSON.stringify(items);
})()
"""


class _Pipe:
    """Chromium's DevTools protocol over --remote-debugging-pipe (fd 3 in, fd 4 out)."""

    def __init__(self, exe: str):
        import os
        import queue
        import threading

        self._in_r, self._in_w = os.pipe()      # we write commands, chromium reads fd 3
        self._out_r, self._out_w = os.pipe()    # chromium writes fd 4, we read
        self.proc = subprocess.Popen(
            [exe, "--headless=new", "--no-sandbox", "--disable-gpu", "--mute-audio",
             "--autoplay-policy=no-user-gesture-required", "--no-first-run",
             "--disable-extensions", "--remote-debugging-pipe", "about:blank"],
            pass_fds=(3, 4), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            preexec_fn=self._child_fds)
        os.close(self._in_r)
        os.close(self._out_w)
        self.events: "queue.Queue[dict]" = queue.Queue()
        self.replies: dict[int, dict] = {}
        self._cv = threading.Condition()
        self._id = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _child_fds(self) -> None:
        """In the child: the two pipe ends become fds 3 and 4 (moved high first, so neither
        overwrites the other)."""
        import fcntl
        import os

        a = fcntl.fcntl(self._in_r, fcntl.F_DUPFD, 20)
        b = fcntl.fcntl(self._out_w, fcntl.F_DUPFD, 20)
        os.dup2(a, 3)
        os.dup2(b, 4)

    def _read(self) -> None:
        import os

        buf = b""
        while True:
            chunk = os.read(self._out_r, 1 << 16)
            if not chunk:
                return
            buf += chunk
            while b"\0" in buf:
                raw, buf = buf.split(b"\0", 1)
                msg = json.loads(raw)
                if "id" in msg:
                    with self._cv:
                        self.replies[msg["id"]] = msg
                        self._cv.notify_all()
                else:
                    self.events.put(msg)

    def call(self, method: str, params: dict | None = None, session: str | None = None,
             timeout: float = 60.0) -> dict:
        import os

        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._in_w, json.dumps(msg).encode() + b"\0")
        with self._cv:
            if not self._cv.wait_for(lambda: self._id in self.replies, timeout):
                raise RuntimeError(f"chromium did not answer {method}")
            reply = self.replies.pop(self._id)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    def close(self) -> None:
        import os

        try:
            self.call("Browser.close", timeout=5)
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        os.close(self._in_w)


def chromium() -> str | None:
    """The Chromium executable, or None (install the Debian package ``chromium``)."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def check_page(page: Path, timeout_s: float = 90.0) -> dict:
    """Load ``page`` and return the findings: ``{"items": [{"kind", "i", "ok", ...}],
    "errors": [...]}`` (errors: script exceptions, console errors, failed resource loads)."""
    import queue
    import time

    exe = chromium()
    if exe is None:
        raise RuntimeError("chromium is not installed")
    if not Path(page).is_file():
        raise FileNotFoundError(page)
    cdp = _Pipe(exe)
    try:
        target = cdp.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = cdp.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            cdp.call(f"{domain}.enable", session=session)
        cdp.call("Page.navigate", {"url": Path(page).resolve().as_uri()}, session=session)
        errors: list[str] = []
        end = time.monotonic() + timeout_s

        def drain(block: bool) -> None:
            while True:
                try:
                    ev = cdp.events.get(timeout=0.2 if block else 0)
                except queue.Empty:
                    return
                m, p = ev.get("method"), ev.get("params", {})
                if m == "Runtime.exceptionThrown":
                    d = p["exceptionDetails"]
                    errors.append("exception: " + d.get("exception", {}).get("description", d.get("text", "")))
                elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                    errors.append("console.error: " + " ".join(str(a.get("value", a.get("description", "")))
                                                               for a in p.get("args", [])))
                elif m == "Log.entryAdded" and p["entry"].get("level") == "error":
                    errors.append("log: " + p["entry"].get("text", "") + " " + p["entry"].get("url", "")[:80])
                if block:
                    block = False

        url = Path(page).resolve().as_uri()
        while time.monotonic() < end:          # the navigated page (not about:blank) loaded
            drain(True)
            st = cdp.call("Runtime.evaluate", {"expression": "[location.href, document.readyState]",
                                               "returnByValue": True}, session=session)
            if st["result"]["value"] == [url, "complete"]:
                break
        else:
            raise RuntimeError(f"{page}: the page did not finish loading in {timeout_s:.0f} s")
        res = cdp.call("Runtime.evaluate", {"expression": CHECK, "awaitPromise": True,
                                            "returnByValue": True}, session=session,
                       timeout=timeout_s)
        if "exceptionDetails" in res:
            raise RuntimeError(f"the page check failed: {res['exceptionDetails']}")
        time.sleep(0.3)
        drain(False)
        return {"items": json.loads(res["result"]["value"]), "errors": errors}
    finally:
        cdp.close()


def problems(result: dict) -> list[str]:
    """Every failed image or video and every page error, as lines (empty: the page is fine)."""
    out = [f"{it['kind']} #{it['i']}: {it.get('why', 'did not decode')}"
           for it in result["items"] if not it["ok"]]
    return out + list(result["errors"])
