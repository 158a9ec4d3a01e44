"""A small W3C WebDriver client (stdlib only) for Debian's headless Chromium and chromedriver.

Used by the browser test of heli-compare's page: start ``chromedriver`` on a
free localhost port, open one headless session, navigate, run a script in the
page, take a screenshot, and shut everything down.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

CHROMIUM = ("chromium", "chromium-browser", "google-chrome")
#: Flags for a quiet, self-contained headless run (no network beyond localhost, a fresh
#: profile, no GPU in a container).
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--window-size=1200,900")


def find() -> tuple[str | None, str | None]:
    """Paths of chromium and chromedriver, or None where absent."""
    browser = next((shutil.which(b) for b in CHROMIUM if shutil.which(b)), None)
    return browser, shutil.which("chromedriver")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Browser:
    """One headless Chromium session driven through chromedriver (a context manager)."""

    def __init__(self, browser: str, driver: str, timeout: float = 60.0):
        self.port = free_port()
        self.profile = tempfile.mkdtemp(prefix="helilab-chromium-")
        self.log = Path(self.profile) / "chromedriver.log"
        self.proc = subprocess.Popen([driver, f"--port={self.port}", f"--log-path={self.log}"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.base = f"http://127.0.0.1:{self.port}"
        self.timeout = timeout
        deadline = time.monotonic() + 20
        while True:
            try:
                self._call("GET", "/status")
                break
            except OSError:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.close()
                    raise RuntimeError(f"chromedriver did not start (log {self.log})") from None
                time.sleep(0.1)
        caps = {"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": browser, "args": [*FLAGS, f"--user-data-dir={self.profile}/profile"]}}}}
        self.session = self._call("POST", "/session", caps)["sessionId"]

    def _call(self, method: str, path: str, body: dict | None = None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                out = json.loads(r.read() or b"{}")
        except urllib.error.HTTPError as exc:
            raise RuntimeError(f"WebDriver {method} {path}: {exc.read()[:500]!r}") from None
        return out.get("value", out)

    def get(self, url: str) -> None:
        """Navigate and wait for the page's load event (WebDriver's default page strategy)."""
        self._call("POST", f"/session/{self.session}/url", {"url": url})

    def run(self, script: str, *args):
        """Run ``script`` (a function body) in the page; its return value."""
        return self._call("POST", f"/session/{self.session}/execute/sync",
                          {"script": script, "args": list(args)})

    def screenshot(self, path: str | os.PathLike) -> Path:
        """A PNG of the viewport at ``path``."""
        png = base64.b64decode(self._call("GET", f"/session/{self.session}/screenshot"))
        path = Path(path)
        path.write_bytes(png)
        return path

    def close(self) -> None:
        try:
            if getattr(self, "session", None):
                self._call("DELETE", f"/session/{self.session}")
        except (OSError, RuntimeError):
            pass
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
            shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
