"""Headless Chromium driven over the DevTools protocol on a pipe, in plain Python.

``chromium --remote-debugging-pipe`` reads commands from file descriptor 3 and writes replies
and events to descriptor 4, each message one JSON object terminated by a NUL byte. This
helper opens a page (a file:// URL), records every console message, uncaught exception, log
entry and network request the page makes, and captures a full-page PNG screenshot.

    with Chromium() as browser:
        visit = browser.visit(path, screenshot=True)
    visit.console_errors, visit.exceptions, visit.requests, visit.png
"""

from __future__ import annotations

import base64
import fcntl
import json
import math
import os
import select
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path


class BrowserError(RuntimeError):
    pass


def chromium_binary() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


@dataclass
class Visit:
    url: str
    console: list[dict] = field(default_factory=list)  # {"type", "text"}
    exceptions: list[str] = field(default_factory=list)
    log_entries: list[dict] = field(default_factory=list)  # {"level", "text", "url"}
    requests: list[str] = field(default_factory=list)  # every URL other than the page itself and data:
    failed: list[str] = field(default_factory=list)
    png: bytes | None = None
    pdf: bytes | None = None
    size: tuple[int, int] | None = None  # CSS px of the full page

    @property
    def console_errors(self) -> list[str]:
        errors = [m["text"] for m in self.console if m["type"] in ("error", "assert")]
        errors += [e["text"] for e in self.log_entries if e["level"] == "error"]
        return errors


class Chromium:
    """One headless Chromium process with a pipe to its DevTools endpoint."""

    def __init__(self, binary: str | None = None, timeout: float = 60.0):
        self.binary = binary or chromium_binary()
        if not self.binary:
            raise BrowserError("no chromium binary on PATH (apt-get install chromium)")
        self.timeout = timeout
        self._next_id = 0
        self._buffer = b""
        self._events: list[dict] = []
        self.pid = None

    # ------------------------------------------------------------ process and pipe
    def __enter__(self) -> Chromium:
        self._profile = tempfile.mkdtemp(prefix="c2-chromium-")
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        # Out of the way of 3 and 4 before the child's dup2 onto them.
        hi_r = fcntl.fcntl(to_child_r, fcntl.F_DUPFD_CLOEXEC, 10)
        hi_w = fcntl.fcntl(from_child_w, fcntl.F_DUPFD_CLOEXEC, 10)
        os.close(to_child_r)
        os.close(from_child_w)
        args = [
            self.binary,
            "--headless=new",
            "--no-sandbox",
            "--remote-debugging-pipe",
            f"--user-data-dir={self._profile}",
            "--disable-gpu",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-extensions",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--mute-audio",
            "about:blank",
        ]
        actions = [
            (os.POSIX_SPAWN_DUP2, hi_r, 3),
            (os.POSIX_SPAWN_DUP2, hi_w, 4),
            (os.POSIX_SPAWN_OPEN, 0, os.devnull, os.O_RDONLY, 0),
            (os.POSIX_SPAWN_OPEN, 1, os.devnull, os.O_WRONLY, 0),
            (os.POSIX_SPAWN_OPEN, 2, os.devnull, os.O_WRONLY, 0),
        ]
        try:
            self.pid = os.posix_spawn(self.binary, args, os.environ, file_actions=actions, setpgroup=0)
        finally:
            os.close(hi_r)
            os.close(hi_w)
        self._write_fd, self._read_fd = to_child_w, from_child_r
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self.pid:
                try:
                    self.call("Browser.close", timeout=5)
                except (BrowserError, OSError):
                    pass
                deadline = time.monotonic() + 5
                while time.monotonic() < deadline:
                    done, _ = os.waitpid(self.pid, os.WNOHANG)
                    if done:
                        break
                    time.sleep(0.05)
                else:
                    os.killpg(self.pid, signal.SIGKILL)  # the group spawned for this browser only
                    os.waitpid(self.pid, 0)
        finally:
            for fd in (self._write_fd, self._read_fd):
                try:
                    os.close(fd)
                except OSError:
                    pass
            shutil.rmtree(self._profile, ignore_errors=True)

    def _send(self, message: dict) -> None:
        data = json.dumps(message).encode() + b"\0"
        while data:
            n = os.write(self._write_fd, data)
            data = data[n:]

    def _receive(self, deadline: float) -> dict:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise BrowserError("timed out waiting for chromium")
            ready, _, _ = select.select([self._read_fd], [], [], left)
            if not ready:
                continue
            chunk = os.read(self._read_fd, 1 << 20)
            if not chunk:
                raise BrowserError("chromium closed its DevTools pipe")
            self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(raw)

    def call(self, method: str, params: dict | None = None, session: str | None = None, timeout: float | None = None):
        """Send one command and return its result; events arriving meanwhile are queued."""
        self._next_id += 1
        msg_id = self._next_id
        message = {"id": msg_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        self._send(message)
        deadline = time.monotonic() + (timeout or self.timeout)
        while True:
            reply = self._receive(deadline)
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self._events.append(reply)

    def _wait_event(self, method: str, session: str, timeout: float) -> dict:
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            for ev in self._events[seen:]:
                if ev.get("method") == method and ev.get("sessionId") == session:
                    return ev
            seen = len(self._events)
            self._events.append(self._receive(deadline))

    def _drain(self, quiet: float) -> None:
        """Collect events until none arrives for ``quiet`` seconds."""
        while True:
            try:
                self._events.append(self._receive(time.monotonic() + quiet))
            except BrowserError as err:
                if "timed out" in str(err):
                    return
                raise

    # ------------------------------------------------------------ a page visit
    def visit(
        self,
        path: Path | str,
        *,
        screenshot: bool = False,
        width: int = 1280,
        height: int = 900,
        media: str | None = None,
        clip_below: str | None = None,
        pdf: bool = False,
    ) -> Visit:
        """Load the page; optionally a full-page PNG (cut below the element ``clip_below``, a CSS selector)
        and a printed PDF (``Page.printToPDF``, print media)."""
        url = Path(path).resolve().as_uri()
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        self._events.clear()
        for domain in ("Page", "Network", "Runtime", "Log"):
            self.call(f"{domain}.enable", session=session)
        self.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
            session=session,
        )
        if media:
            self.call("Emulation.setEmulatedMedia", {"media": media}, session=session)
        nav = self.call("Page.navigate", {"url": url}, session=session)
        if nav.get("errorText"):
            raise BrowserError(f"navigation to {url} failed: {nav['errorText']}")
        self._wait_event("Page.loadEventFired", session, self.timeout)
        self._drain(0.5)
        visit = Visit(url)
        if screenshot:
            metrics = self.call("Page.getLayoutMetrics", session=session)
            content = metrics.get("cssContentSize") or metrics["contentSize"]
            w, h = int(content["width"]), int(content["height"])
            if clip_below:
                found = self.call(
                    "Runtime.evaluate",
                    {
                        "expression": f"(() => {{ const e = document.querySelector({json.dumps(clip_below)});"
                        " return e ? e.getBoundingClientRect().bottom + window.scrollY : null; })()",
                        "returnByValue": True,
                    },
                    session=session,
                )
                bottom = found.get("result", {}).get("value")
                if bottom is None:
                    raise BrowserError(f"no element {clip_below!r} to clip the screenshot at")
                h = min(h, int(math.ceil(bottom)) + 16)
            visit.size = (w, h)
            shot = self.call(
                "Page.captureScreenshot",
                {
                    "format": "png",
                    "captureBeyondViewport": True,
                    "clip": {"x": 0, "y": 0, "width": w, "height": h, "scale": 1},
                },
                session=session,
                timeout=self.timeout,
            )
            visit.png = base64.b64decode(shot["data"])
        if pdf:
            printed = self.call(
                "Page.printToPDF",
                {"printBackground": True, "preferCSSPageSize": True},
                session=session,
                timeout=self.timeout,
            )
            visit.pdf = base64.b64decode(printed["data"])
        self._drain(0.2)
        for ev in self._events:
            if ev.get("sessionId") != session:
                continue
            method, params = ev.get("method"), ev.get("params", {})
            if method == "Runtime.consoleAPICalled":
                text = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
                visit.console.append({"type": params.get("type"), "text": text})
            elif method == "Runtime.exceptionThrown":
                details = params.get("exceptionDetails", {})
                visit.exceptions.append(details.get("exception", {}).get("description") or details.get("text", ""))
            elif method == "Log.entryAdded":
                entry = params.get("entry", {})
                visit.log_entries.append(
                    {"level": entry.get("level"), "text": entry.get("text"), "url": entry.get("url")}
                )
            elif method == "Network.requestWillBeSent":
                req = params.get("request", {}).get("url", "")
                if req != url and not req.startswith("data:"):
                    visit.requests.append(req)
            elif method == "Network.loadingFailed":
                visit.failed.append(params.get("errorText", ""))
        self.call("Target.closeTarget", {"targetId": target})
        return visit
