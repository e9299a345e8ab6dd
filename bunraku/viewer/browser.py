"""Driving the viewer page in headless Chromium: Debian's ``chromium`` through Playwright's
Python package (never ``playwright install``, which downloads a browser). The flags are the
ones measured to work without a display or GPU (``docs/stack.md``, "The browser"):
WebGL2 then runs on SwiftShader. Used by the browser tests and ``benchmarks/bench_viewer.py``.
"""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--enable-unsafe-swiftshader",
]


def launch(playwright, profile_dir: Path | str, **kwargs):
    """A persistent Chromium context on a fresh profile directory (Playwright refuses
    ``--user-data-dir`` in args). ``kwargs`` go to ``launch_persistent_context``."""
    return playwright.chromium.launch_persistent_context(
        str(profile_dir), executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True, **kwargs
    )


def open_viewer(context, url: str, errors: list | None = None, timeout_ms: float = 30000):
    """A new page on ``url``, waited for until the viewer is ready or shows its error.
    Uncaught page exceptions are appended to ``errors`` when given. Returns (page, state)
    with state "ready" or "error"."""
    page = context.new_page()
    page.set_default_timeout(timeout_ms)
    if errors is not None:
        page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    state = page.evaluate("window.bunraku.ready")
    return page, state


def pixels(shot: dict) -> np.ndarray:
    """``{width, height, data: base64}`` from the page's readCanvas/snapshotPixels hooks ->
    (height, width, 4) uint8 premultiplied RGBA, rows top-down."""
    raw = np.frombuffer(base64.b64decode(shot["data"]), np.uint8)
    return raw.reshape(shot["height"], shot["width"], 4)
