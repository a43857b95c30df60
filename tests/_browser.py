"""Headless Chromium, driven over the DevTools protocol, for the tests that look at a page.

``chromium --screenshot`` takes its picture when the page has loaded, which for a page that
builds itself over a websocket (Dask's bokeh dashboard) is before anything is drawn.
:func:`screenshot` instead loads the page, waits (with a deadline) until a JavaScript
condition holds, and then captures it.  The protocol's websocket is spoken with tornado's
client (tornado comes with distributed).
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

#: the Debian package's command names
CHROMIUM = ("chromium", "chromium-browser", "google-chrome")


def find_chromium() -> str | None:
    """The headless browser's command, or None."""
    for name in CHROMIUM:
        path = shutil.which(name)
        if path:
            return path
    return None


class PageError(RuntimeError):
    """The page did not load, or the condition never held, within the deadline."""


async def _drive(ws_url: str, url: str, ready_js: str, deadline: float, size) -> tuple:
    from tornado.websocket import websocket_connect

    conn = await asyncio.wait_for(websocket_connect(ws_url, max_message_size=256 << 20),
                                  timeout=max(deadline - time.monotonic(), 1.0))
    ids = iter(range(1, 1 << 30))

    async def call(method: str, session: str | None = None, **params):
        """One DevTools command (to the browser, or to the page's ``session``), and its
        answer before the deadline."""
        i = next(ids)
        msg = {"id": i, "method": method, "params": params}
        if session is not None:
            msg["sessionId"] = session
        conn.write_message(json.dumps(msg))
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise PageError(f"no answer to {method} before the deadline")
            answer = await asyncio.wait_for(conn.read_message(), timeout=left)
            if answer is None:
                raise PageError("the browser closed the DevTools connection")
            doc = json.loads(answer)
            if doc.get("id") == i:
                if "error" in doc:
                    raise PageError(f"{method}: {doc['error']}")
                return doc.get("result", {})

    targets = await call("Target.getTargets")
    page = next(t for t in targets["targetInfos"] if t["type"] == "page")
    session = (await call("Target.attachToTarget", targetId=page["targetId"],
                          flatten=True))["sessionId"]

    def scall(method: str, **params):
        return call(method, session, **params)

    await scall("Emulation.setDeviceMetricsOverride", width=size[0], height=size[1],
                deviceScaleFactor=1, mobile=False)
    nav = await scall("Page.navigate", url=url)
    if nav.get("errorText"):
        raise PageError(f"{url}: {nav['errorText']}")
    value = None
    while time.monotonic() < deadline:
        res = await scall("Runtime.evaluate", expression=ready_js, returnByValue=True)
        value = res.get("result", {}).get("value")
        if value:
            break
        await asyncio.sleep(0.5)
    else:
        raise PageError(f"{url}: the page was not ready before the deadline ({ready_js} is "
                        f"{value!r})")
    await asyncio.sleep(1.0)  # a last frame: the plots draw what the document holds
    shot = await scall("Page.captureScreenshot", format="png")
    title = (await scall("Runtime.evaluate", expression="document.title",
                         returnByValue=True))["result"].get("value")
    conn.close()
    return base64.b64decode(shot["data"]), value, title


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """End chromium and every process of its group (renderer, zygote, crash handler), and
    wait for them: the browser's own exit does not end its helpers, which were still writing
    into the profile directory while it was being removed ("Directory not empty")."""
    def signal_group(sig) -> bool:
        try:
            os.killpg(proc.pid, sig)
            return True
        except ProcessLookupError:  # the group is gone
            return False

    signal_group(signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        signal_group(signal.SIGKILL)
        proc.wait(timeout=timeout)
    end = time.monotonic() + timeout
    while signal_group(0):  # (signal 0: does any process of the group remain?)
        if time.monotonic() > end:
            signal_group(signal.SIGKILL)
            break
        time.sleep(0.05)


def screenshot(url: str, out: Path, ready_js: str = "document.readyState === 'complete'",
               timeout: float = 90.0, size=(1280, 900)) -> dict:
    """Load ``url`` in headless Chromium, wait until ``ready_js`` is truthy (at most
    ``timeout`` s in all), write a PNG screenshot to ``out``.

    Returns ``{"ready": value of ready_js, "title": the page's title, "bytes": PNG size}``.

    Raises
    ------
    PageError
        No browser, the page failed, or the condition never held in time.
    """
    exe = find_chromium()
    if exe is None:
        raise PageError("no chromium on PATH")
    deadline = time.monotonic() + timeout
    with tempfile.TemporaryDirectory(prefix="ftoc-chromium-") as profile:
        proc = subprocess.Popen(
            [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
             "--no-first-run", "--remote-debugging-port=0", f"--user-data-dir={profile}",
             f"--window-size={size[0]},{size[1]}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
            start_new_session=True)  # its own process group: see _stop
        try:
            port_file = Path(profile) / "DevToolsActivePort"
            while not port_file.exists() or not port_file.read_text().strip():
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise PageError("chromium did not open its DevTools port")
                time.sleep(0.1)
            port, path = port_file.read_text().split()[:2]
            if not re.fullmatch(r"\d+", port):
                raise PageError(f"chromium's DevToolsActivePort is {port!r}")
            ws_url = f"ws://127.0.0.1:{port}{path}"
            try:
                png, value, title = asyncio.run(_drive(ws_url, url, ready_js, deadline, size))
            except TimeoutError:
                raise PageError(f"{url}: no answer from the browser within {timeout} s") from None
        finally:
            _stop(proc)
    out.write_bytes(png)
    return {"ready": value, "title": title, "bytes": len(png)}


if __name__ == "__main__":  # python tests/_browser.py URL OUT.png [READY_JS]
    import sys

    print(screenshot(sys.argv[1], Path(sys.argv[2]), *sys.argv[3:4]), file=sys.stderr)
    os._exit(0)
