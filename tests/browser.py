"""A minimal headless-Chromium driver over the DevTools protocol (for the report tests).

Starts Debian's ``chromium`` with a fresh profile and every background
service off, opens one page, and records what the page did: console
messages and exceptions, every network request, and a screenshot.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

CHROMIUM_FLAGS = [
    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-default-apps", "--disable-extensions", "--mute-audio", "--remote-debugging-port=0",
]


def chromium_path() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


@dataclass
class PageVisit:
    console: list = field(default_factory=list)      # (level, text)
    exceptions: list = field(default_factory=list)   # text
    requests: list = field(default_factory=list)     # url
    screenshot_png: bytes = b""
    title: str = ""

    @property
    def errors(self) -> list:
        return [t for lvl, t in self.console if lvl in ("error", "assert")] + self.exceptions


def visit(url: str, *, width: int = 1280, height: int = 2400, timeout: float = 60.0) -> PageVisit:
    """Load ``url`` in headless Chromium and return what happened."""
    import websocket  # websocket-client, a test dependency

    exe = chromium_path()
    if exe is None:
        raise RuntimeError("chromium is not installed (apt-get install chromium)")
    profile = tempfile.mkdtemp(prefix="pmbc-chromium-")
    proc = subprocess.Popen([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
                             "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        port_file = Path(profile) / "DevToolsActivePort"
        t0 = time.time()
        while not port_file.exists() or not port_file.read_text().strip():
            if time.time() - t0 > timeout or proc.poll() is not None:
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        import urllib.request

        targets = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10).read())
        page = next(t for t in targets if t.get("type") == "page")
        ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=timeout, suppress_origin=True)
        out = PageVisit()
        counter = iter(range(1, 10**6))

        def send(method, **params):
            i = next(counter)
            ws.send(json.dumps({"id": i, "method": method, "params": params}))
            while True:
                msg = json.loads(ws.recv())
                if msg.get("id") == i:
                    if "error" in msg:
                        raise RuntimeError(f"{method}: {msg['error']}")
                    return msg.get("result", {})
                record(msg)

        def record(msg):
            m, p = msg.get("method"), msg.get("params", {})
            if m == "Runtime.consoleAPICalled":
                out.console.append((p.get("type"), " ".join(str(a.get("value", a.get("description", "")))
                                                             for a in p.get("args", []))))
            elif m == "Runtime.exceptionThrown":
                out.exceptions.append(p.get("exceptionDetails", {}).get("text", "exception"))
            elif m == "Log.entryAdded":
                e = p.get("entry", {})
                if e.get("level") == "error":
                    out.console.append(("error", e.get("text", "")))
            elif m == "Network.requestWillBeSent":
                out.requests.append(p.get("request", {}).get("url", ""))

        for domain in ("Runtime", "Log", "Network", "Page"):
            send(f"{domain}.enable")
        send("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
        send("Page.navigate", url=url)
        deadline = time.time() + timeout
        loaded = False
        while time.time() < deadline and not loaded:
            msg = json.loads(ws.recv())
            record(msg)
            loaded = msg.get("method") == "Page.loadEventFired"
        if not loaded:
            raise RuntimeError(f"{url} did not finish loading in {timeout} s")
        time.sleep(0.3)  # let late console messages arrive
        ws.settimeout(0.2)
        try:
            while True:
                record(json.loads(ws.recv()))
        except websocket.WebSocketTimeoutException:
            pass
        ws.settimeout(timeout)
        out.title = send("Runtime.evaluate", expression="document.title").get("result", {}).get("value", "")
        shot = send("Page.captureScreenshot", format="png")
        out.screenshot_png = base64.b64decode(shot["data"])
        ws.close()
        return out
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        shutil.rmtree(profile, ignore_errors=True)


def blank_fraction(png: bytes) -> float:
    """Fraction of pixels that are (almost) the page background colour."""
    import io

    import matplotlib.image as mpimg
    import numpy as np

    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
    bg = np.median(img.reshape(-1, 3), axis=0)
    return float(np.mean(np.all(np.abs(img - bg) < 0.02, axis=-1)))


if os.environ.get("PMBC_BROWSER_DEBUG"):  # pragma: no cover
    import sys

    v = visit(sys.argv[1])
    print(v.console, v.exceptions, v.requests, len(v.screenshot_png))
