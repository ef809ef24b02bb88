"""The report in a real browser: Debian's chromium, headless, driven over the Chrome DevTools protocol.

The page must load from a file:// URL with no console errors and no network requests, show every plot, and its player
must advance frames when played. A screenshot is saved in the test's tmp folder. A tiny stdlib websocket client talks
to chromium (no extra dependency). Skipped only when no chromium binary can be found.
"""
from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf

pytestmark = pytest.mark.browser

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run",
                  "--remote-debugging-port=0", "--window-size=1360,900", "--hide-scrollbars", "about:blank"]
PLOTS = ["foot-height-left", "foot-height-right", "com-height", "grf-vertical", "per-joint-jitter",
         "angular-velocity-histograms"]


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


class WebSocket:
    """Just enough RFC 6455 for CDP: client text frames (masked), server text frames, ping/close handling."""

    def __init__(self, url: str, timeout: float = 30.0):
        assert url.startswith("ws://")
        hostport, _, path = url[5:].partition("/")
        host, _, port = hostport.partition(":")
        self.sock = socket.create_connection((host, int(port)), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
                           ).encode())
        resp = b""
        while b"\r\n\r\n" not in resp:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("websocket handshake: connection closed")
            resp += chunk
        head, _, self.buf = resp.partition(b"\r\n\r\n")
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise ConnectionError(f"websocket handshake failed: {head[:200]!r}")

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("websocket closed")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def send(self, text: str, opcode: int = 1) -> None:
        data = text.encode()
        header = bytes([0x80 | opcode])
        n = len(data)
        if n < 126:
            header += bytes([0x80 | n])
        elif n < 65536:
            header += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            header += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        self.sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def recv(self) -> str:
        message = b""
        while True:
            b0, b1 = self._read(2)
            opcode, n = b0 & 0x0F, b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            mask = self._read(4) if b1 & 0x80 else None
            payload = self._read(n)
            if mask:
                payload = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
            if opcode == 9:  # ping
                self.send(payload.decode(errors="replace"), opcode=10)
                continue
            if opcode == 8:
                raise ConnectionError("websocket closed by the browser")
            message += payload
            if b0 & 0x80:
                return message.decode()

    def close(self) -> None:
        self.sock.close()


class Chromium:
    """A headless chromium with a fresh profile, and a CDP session on its first page."""

    def __init__(self, binary: str, profile: Path):
        # its own process group, so that closing it also ends the renderer and helper processes it started
        self.proc = subprocess.Popen([binary, *CHROMIUM_FLAGS, f"--user-data-dir={profile}"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not (port_file.exists() and port_file.read_text().count("\n") >= 1):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                raise RuntimeError("chromium did not start its DevTools endpoint")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        targets = []
        while not targets:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                    targets = [t for t in json.load(r) if t.get("type") == "page"]
            except OSError:
                if time.monotonic() > deadline:
                    self.close()
                    raise
            if not targets:
                if time.monotonic() > deadline:
                    self.close()
                    raise RuntimeError("chromium opened no page target")
                time.sleep(0.1)
        self.ws = WebSocket(targets[0]["webSocketDebuggerUrl"])
        self.next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        my_id = self.next_id
        self.ws.send(json.dumps({"id": my_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == my_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def evaluate(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            v = self.evaluate(expression)
            if v:
                return v
            time.sleep(0.1)
        raise TimeoutError(f"timed out waiting for {expression}")

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and failed loads seen so far."""
        out = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.exceptionThrown":
                out.append(json.dumps(p.get("exceptionDetails", {}))[:500])
            elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append(json.dumps(p.get("args", []))[:500])
            elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append(p["entry"].get("text", "")[:500])
        return out

    def requests(self) -> list[str]:
        return [e["params"]["request"]["url"] for e in self.events if e.get("method") == "Network.requestWillBeSent"]

    def close(self) -> None:
        try:
            if hasattr(self, "ws"):
                self.ws.close()
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)  # stragglers of this browser's own group
            except (ProcessLookupError, PermissionError):
                pass


@pytest.fixture(scope="module")
def chromium_binary():
    binary = find_chromium()
    if binary is None:
        pytest.skip("chromium not found (`.ci/run` installs Debian's chromium with apt)")
    return binary


def open_page(binary: str, tmp_path: Path, html: Path, query: str = "") -> Chromium:
    profile = tmp_path / "profile"
    profile.mkdir()
    browser = Chromium(binary, profile)
    for domain in ("Runtime", "Log", "Network", "Page"):
        browser.call(f"{domain}.enable")
    browser.call("Page.navigate", url=html.resolve().as_uri() + query)
    browser.wait_for("document.readyState === 'complete' && !!window.motionfixPlayer")
    return browser


def screenshot(browser: Chromium, path: Path) -> Path:
    height = int(browser.evaluate("document.documentElement.scrollHeight"))
    browser.call("Emulation.setDeviceMetricsOverride", width=1360, height=min(height, 6000), deviceScaleFactor=1,
                 mobile=False)
    time.sleep(0.3)
    shot = browser.call("Page.captureScreenshot", format="png", captureBeyondViewport=True)
    path.write_bytes(base64.b64decode(shot["data"]))
    return path


def noisy(motion: mf.Motion, seed: int = 0, sigma: float = 0.03) -> mf.Motion:
    rng = np.random.default_rng(seed)
    joints = {k: v + rng.normal(0, sigma, v.shape) for k, v in motion.joint_rotations.items()}
    return motion.replace(root_position=motion.root_position + rng.normal(0, sigma / 3, motion.root_position.shape),
                          joint_rotations=joints).with_note("warnings", "test: gaussian noise added")


def test_report_in_chromium(chromium_binary, tmp_path, walk):
    import dataclasses

    import trajopt
    from motionfix import report
    from trajopt.dynamics import solve_dynamics

    gt = walk.slice(0, 30)
    before = noisy(gt)
    result = trajopt.clean(before)
    dyn = solve_dynamics(result.motion, result.contacts, result.ground)
    result = dataclasses.replace(result, motion=dyn.motion, dynamics=dyn)  # a clean whose dynamics stage ran
    html = report.write(before, result.motion, tmp_path / "report.html", result=result, ground_truth=gt)
    browser = open_page(chromium_binary, tmp_path, html)
    try:
        present = browser.evaluate("Array.from(document.querySelectorAll('svg.plot')).map(s => s.dataset.plot)")
        for plot in PLOTS + ["objective-terms", "dynamics-residual"]:
            assert plot in present, f"plot {plot!r} missing from the page ({present})"
        # every plot has drawn content (lines, bars or a message), not just an empty frame
        drawn = browser.evaluate("Array.from(document.querySelectorAll('svg.plot')).map(s => "
                                 "s.querySelectorAll('path.line, rect.bar').length)")
        assert all(n > 0 for n in drawn), drawn  # the dynamics stage ran, so no plot is a placeholder
        rows = browser.evaluate("document.querySelectorAll('#metrics tbody tr').length")
        assert rows >= 3
        solver = browser.evaluate("document.getElementById('solver').innerText")
        assert result.status in solver and "iterations" in solver
        assert browser.evaluate("document.getElementById('player-canvas').dataset.frame") == "0"
        # the canvas shows something: pixels that are not the background colour
        ink = browser.evaluate("""(() => { const c = document.getElementById('player-canvas');
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0;
            for (let i = 0; i < d.length; i += 4) { if (Math.abs(d[i] - 247) + Math.abs(d[i+2] - 251) > 60) n++; }
            return n; })()""")
        assert ink > 500, f"the player canvas is (nearly) blank: {ink} drawn pixels"
        browser.evaluate("document.getElementById('player-play').click()")
        frame = browser.wait_for("(f => f > 3 ? f : 0)(parseInt(document.getElementById('player-canvas')"
                                 ".dataset.frame))", timeout=10)
        assert frame > 3
        browser.evaluate("document.getElementById('player-play').click()")  # pause: the frame stops advancing
        time.sleep(0.2)
        paused = browser.evaluate("window.motionfixPlayer.frame")
        time.sleep(0.4)
        assert browser.evaluate("window.motionfixPlayer.frame") == paused
        # scrubbing sets the frame
        browser.evaluate("(() => { const s = document.getElementById('player-scrub'); s.value = '7';"
                         " s.dispatchEvent(new Event('input')); })()")
        assert browser.evaluate("window.motionfixPlayer.frame") == 7
        browser.evaluate("document.getElementById('player-next').click()")
        assert browser.evaluate("window.motionfixPlayer.frame") == 8
        browser.evaluate("document.getElementById('player-prev').click(); document.getElementById('player-prev')"
                         ".click()")
        assert browser.evaluate("window.motionfixPlayer.frame") == 6
        browser.evaluate("(() => { const s = document.getElementById('player-scrub'); s.value = '7';"
                         " s.dispatchEvent(new Event('input')); })()")
        # the time plots' cursors follow the player: at frame 7's time on the plot's x mapping
        cur = browser.evaluate("""(() => { const s = document.querySelector('svg[data-plot="foot-height-left"]');
            const d = s.dataset; return [parseFloat(s.querySelector('line.cursor').getAttribute('x1')),
            parseFloat(d.x0), parseFloat(d.x1), parseFloat(d.px0), parseFloat(d.px1)]; })()""")
        x, x0, x1, p0, p1 = cur
        assert x == pytest.approx(p0 + (7 / gt.fps - x0) / (x1 - x0) * (p1 - p0), abs=0.1)
        # a click on a time plot seeks the player to that time
        x0, x1 = browser.evaluate("""(() => { const s = document.querySelector('svg[data-plot="foot-height-right"]');
            const b = s.getBoundingClientRect(), d = s.dataset, vb = s.viewBox.baseVal;
            const px = parseFloat(d.px0) + 0.4 * (parseFloat(d.px1) - parseFloat(d.px0));
            s.dispatchEvent(new MouseEvent('click', {clientX: b.left + px / vb.width * b.width,
                                                     clientY: b.top + b.height / 2, bubbles: true}));
            return [parseFloat(d.x0), parseFloat(d.x1)]; })()""")
        assert browser.evaluate("window.motionfixPlayer.frame") == round((x0 + 0.4 * (x1 - x0)) * gt.fps)
        shot = screenshot(browser, tmp_path / "report.png")
        assert shot.stat().st_size > 20_000
        assert browser.errors() == []
        external = [u for u in browser.requests() if not u.startswith(("file:", "data:", "about:"))]
        assert external == [], f"the page fetched {external}"
    finally:
        browser.close()


def test_failed_clean_report_renders_and_says_why(chromium_binary, tmp_path, walk):
    from motionfix import report

    html = report.write(noisy(walk, seed=1), None, tmp_path / "failed.html")
    browser = open_page(chromium_binary, tmp_path, html, query="?autoplay")
    try:
        text = browser.evaluate("document.getElementById('summary').innerText")
        assert "Cleaning failed" in text and "no cleaned motion was given" in text
        present = browser.evaluate("Array.from(document.querySelectorAll('svg.plot')).map(s => s.dataset.plot)")
        assert {"foot-height-left", "per-joint-jitter", "angular-velocity-histograms"} <= set(present)
        # ?autoplay starts the player without a click
        assert browser.wait_for("window.motionfixPlayer.frame > 2", timeout=10)
        screenshot(browser, tmp_path / "failed.png")
        assert browser.errors() == []
    finally:
        browser.close()
