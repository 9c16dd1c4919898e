"""Load a report page in headless Chromium: screenshot + console messages.

Used by the report tests (and handy for eyeballing a report on a server). Chromium is
Debian's ``chromium`` package (``apt-get install -y chromium``). The page's console
messages are read from Chromium's own log (``--enable-logging=stderr --v=0``), lines like
``[pid:tid:time:INFO:CONSOLE:12] "message", source: file:///... (12)``; uncaught
exceptions appear there as ``"Uncaught ..."``.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from lemo_phys.errors import MissingDependencyError

log = logging.getLogger(__name__)

CHROMIUM_NAMES: tuple[str, ...] = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
_CONSOLE_RE = re.compile(r":CONSOLE(?:\(\d+\)|:\d+)?\]\s*\"(?P<msg>.*)\", source:")


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome executable on PATH (``$CHROMIUM`` first), or None."""
    env = os.environ.get("CHROMIUM")
    if env and shutil.which(env):
        return shutil.which(env)
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class PageLoad:
    """Result of :func:`load_page`: screenshot path, console messages, error lines, raw log."""

    screenshot: Path
    console: list[str]
    errors: list[str]
    log: str


def load_page(html_path: str | Path, screenshot: str | Path, *, width: int = 1280, height: int = 2400, timeout_s: float = 90.0) -> PageLoad:
    """Open ``html_path`` in headless Chromium, save a PNG screenshot, collect console output.

    ``errors`` holds console messages starting with "Uncaught" and Chromium ``ERROR:CONSOLE``
    lines. Raises :class:`InputError` when no Chromium is installed.
    """
    exe = find_chromium()
    if exe is None:
        raise MissingDependencyError("no Chromium found on PATH; install it with: apt-get install -y chromium")
    html_path = Path(html_path).resolve()
    screenshot = Path(screenshot).resolve()
    with tempfile.TemporaryDirectory(prefix="lemo-chromium-") as profile:
        cmd = [
            exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-extensions",
            "--allow-file-access-from-files", f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0",
            "--virtual-time-budget=5000", f"--window-size={width},{height}", f"--screenshot={screenshot}",
            html_path.as_uri(),
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    text = proc.stdout + proc.stderr
    console = [m.group("msg") for m in map(_CONSOLE_RE.search, text.splitlines()) if m]
    errors = [c for c in console if c.startswith("Uncaught")]
    errors += [line for line in text.splitlines() if "ERROR:CONSOLE" in line]
    if proc.returncode != 0 or not screenshot.is_file():
        raise RuntimeError(f"chromium failed (exit {proc.returncode}): {text[-2000:]}")
    return PageLoad(screenshot, console, errors, text)
