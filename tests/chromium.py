"""Headless Chromium for the tests, driven over the DevTools protocol through a pipe
(``--remote-debugging-pipe``: Chromium reads commands on its fd 3 and answers on its fd 4, one
JSON message each, ended by a NUL byte), so that no websocket library is needed.

:func:`find_chromium` says where the browser is, or why there is none; the tests skip with
that reason. WebGL runs in software (SwiftShader), so no GPU is needed.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time

#: Where to look, in order (``QUADDQN_CHROMIUM`` first, when set).
NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--hide-scrollbars",
    "--mute-audio",
)


def find_chromium() -> tuple[str | None, str]:
    """(path of a Chromium binary, "") or (None, why there is none)."""
    chosen = os.environ.get("QUADDQN_CHROMIUM")
    if chosen:
        path = shutil.which(chosen)
        return (path, "") if path else (None, f"QUADDQN_CHROMIUM={chosen}: not found")
    for name in NAMES:
        path = shutil.which(name)
        if path:
            return path, ""
    return None, (
        "no Chromium on PATH (looked for " + ", ".join(NAMES) + "); `make test` installs "
        "Debian's chromium where apt-get and root are at hand"
    )


def _above(fd: int, lowest: int) -> int:
    """``fd`` moved to a number at least ``lowest``."""
    moved = fcntl.fcntl(fd, fcntl.F_DUPFD, lowest)
    os.close(fd)
    return moved


class Chromium:
    """One headless Chromium with one page (a ``width`` x ``height`` window)."""

    def __init__(self, binary: str, width: int = 1280, height: int = 800, timeout_s: float = 60):
        self.timeout_s = timeout_s
        self.profile = tempfile.TemporaryDirectory(prefix="quaddqn-chromium-")
        commands_r, self._commands_w = os.pipe()
        self._answers_r, answers_w = os.pipe()
        # Out of the way of 3 and 4, which the trampoline below gives them.
        commands_r, answers_w = (_above(fd, 10) for fd in (commands_r, answers_w))
        argv = [
            binary,
            *FLAGS,
            f"--user-data-dir={self.profile.name}",
            f"--window-size={width},{height}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        # A small trampoline gives the pipes the numbers Chromium expects (3: commands,
        # 4: answers), then becomes Chromium.
        trampoline = (
            "import os, sys; r, w = int(sys.argv[1]), int(sys.argv[2]); "
            "os.dup2(r, 3); os.dup2(w, 4); os.close(r); os.close(w); "
            "os.execv(sys.argv[3], sys.argv[3:])"
        )
        self.log = tempfile.TemporaryFile()
        self.process = subprocess.Popen(
            [sys.executable, "-c", trampoline, str(commands_r), str(answers_w), *argv],
            pass_fds=(commands_r, answers_w),
            stdin=subprocess.DEVNULL,
            stdout=self.log,
            stderr=self.log,
        )
        os.close(commands_r)
        os.close(answers_w)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict] = []
        self.session = None
        try:
            target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            attached = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})
            self.session = attached["sessionId"]
            self.send("Page.enable")
            self.send("Runtime.enable")
            self.send(
                "Emulation.setDeviceMetricsOverride",
                {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
            )
        except (OSError, RuntimeError, TimeoutError) as exc:
            log = self.log_text()
            self.close()
            raise RuntimeError(f"Chromium did not start ({exc}); its log:\n{log}") from None

    # -------------------------------------------------------------- protocol

    def _read_message(self, deadline: float) -> dict:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("Chromium did not answer in time")
            ready, _, _ = select.select([self._answers_r], [], [], left)
            if not ready:
                continue
            chunk = os.read(self._answers_r, 1 << 20)
            if not chunk:
                raise RuntimeError(f"Chromium closed the pipe; its log:\n{self.log_text()}")
            self._buffer += chunk
        message, _, self._buffer = self._buffer.partition(b"\0")
        return json.loads(message)

    def send(self, method: str, params: dict | None = None, browser: bool = False) -> dict:
        """Send one command (to the page unless ``browser``) and wait for its answer."""
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params or {}}
        if self.session is not None and not browser:
            message["sessionId"] = self.session
        os.write(self._commands_w, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + self.timeout_s
        while True:
            answer = self._read_message(deadline)
            if answer.get("id") == self._next_id:
                if "error" in answer:
                    raise RuntimeError(f"{method}: {answer['error']}")
                return answer.get("result", {})
            self.events.append(answer)

    def evaluate(self, expression: str):
        """The value of a JavaScript expression in the page (promises awaited)."""
        result = self.send(
            "Runtime.evaluate",
            {"expression": expression, "returnByValue": True, "awaitPromise": True},
        )
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float = 60.0, every_s: float = 0.1):
        """Poll ``expression`` until it is truthy; its value."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"{expression}: still {value!r} after {timeout_s} s")
            time.sleep(every_s)

    # -------------------------------------------------------------- pages

    def open(self, url: str) -> None:
        """Navigate to ``url`` and wait for its load event."""
        self.events.clear()
        self.send("Page.navigate", {"url": url})
        deadline = time.monotonic() + self.timeout_s
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            self.events.append(self._read_message(deadline))

    def screenshot(self, clip: dict | None = None) -> bytes:
        """A PNG of the page (or of ``clip``: x, y, width, height in CSS pixels)."""
        params: dict = {"format": "png"}
        if clip is not None:
            params["clip"] = {**clip, "scale": 1}
        return base64.b64decode(self.send("Page.captureScreenshot", params)["data"])

    def console_errors(self) -> list[str]:
        """Exceptions thrown in the page and console errors seen so far."""
        out = []
        for event in self.events:
            method, params = event.get("method"), event.get("params", {})
            if method == "Runtime.exceptionThrown":
                details = params.get("exceptionDetails", {})
                out.append(str(details.get("exception", {}).get("description") or details))
            elif method == "Runtime.consoleAPICalled" and params.get("type") == "error":
                out.append(
                    " ".join(str(a.get("value", a.get("description"))) for a in params["args"])
                )
        return out

    def requests(self) -> list[str]:
        """URLs the page asked the network for (needs ``Network.enable`` first)."""
        return [
            e["params"]["request"]["url"]
            for e in self.events
            if e.get("method") == "Network.requestWillBeSent"
        ]

    def log_text(self) -> str:
        self.log.seek(0)
        return self.log.read().decode(errors="replace")[-4000:]

    def close(self) -> None:
        try:
            self.send("Browser.close", browser=True)
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        for fd in (self._commands_w, self._answers_r):
            try:
                os.close(fd)
            except OSError:
                pass
        self.log.close()
        self.profile.cleanup()

    def __enter__(self) -> Chromium:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def screenshot_page(page: str, out: str, width: int = 1400, height: int = 800) -> None:
    """Open a quaddqn page (a path, with an optional ``#fragment``) once its viewer is ready and
    has drawn, and write a PNG of the window to ``out``."""
    from pathlib import Path

    path, _, fragment = page.partition("#")
    url = Path(path).resolve().as_uri() + (f"#{fragment}" if fragment else "")
    binary, why = find_chromium()
    if binary is None:
        raise SystemExit(why)
    with Chromium(binary, width=width, height=height) as chromium:
        chromium.open(url)
        chromium.wait_for("window.quaddqn && window.quaddqn.ready && window.quaddqn.renders > 0")
        time.sleep(0.5)
        Path(out).write_bytes(chromium.screenshot())


if __name__ == "__main__":
    # python tests/chromium.py PAGE.html[#step=90&view=follow] OUT.png [WIDTHxHEIGHT]
    size = sys.argv[3].split("x") if len(sys.argv) > 3 else (1400, 800)
    screenshot_page(sys.argv[1], sys.argv[2], int(size[0]), int(size[1]))
    print(f"wrote {sys.argv[2]}")
