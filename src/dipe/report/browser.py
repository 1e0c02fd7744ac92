"""Render a report in headless Chromium and save a screenshot: proof that the page draws as intended.

Optional by nature: :func:`find_chromium` returns None where no browser is installed, and callers
(the report test) skip the check then. No command option takes a screenshot: call :func:`screenshot`.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from dipe.atomic import make_folder

__all__ = ["find_chromium", "screenshot"]

_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")


def find_chromium() -> str | None:
    """Path of a Chromium-family executable (``DIPE_CHROMIUM`` first), or None."""
    env = os.environ.get("DIPE_CHROMIUM")
    if env:
        return env if Path(env).is_file() else shutil.which(env)
    for name in _NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def screenshot(
    html_path: str | Path,
    png_path: str | Path,
    width: int = 1200,
    height: int = 3000,
    timeout: float = 120.0,
    browser: str | None = None,
) -> Path:
    """Load ``html_path`` from disk in headless Chromium and write a PNG of the first ``height`` pixels.

    The browser runs with networking to the outside denied by the page itself (a self-contained
    report has nothing to fetch); a fresh profile folder keeps it from touching the user's.
    """
    browser = browser or find_chromium()
    if browser is None:
        raise FileNotFoundError("no Chromium found (install chromium or set DIPE_CHROMIUM)")
    html_path, png_path = Path(html_path).resolve(), Path(png_path)
    if not html_path.is_file():
        raise FileNotFoundError(f"report not found: {html_path}")
    make_folder(png_path.parent)
    with tempfile.TemporaryDirectory(prefix="dipe-chromium-") as profile:
        tmp_png = Path(profile) / "shot.png"
        cmd = [
            browser,
            "--headless",
            "--disable-gpu",
            "--no-sandbox",
            "--hide-scrollbars",
            "--disable-dev-shm-usage",
            "--no-first-run",
            f"--user-data-dir={profile}",
            f"--window-size={width},{height}",
            f"--screenshot={tmp_png}",
            "--virtual-time-budget=5000",
            html_path.as_uri(),
        ]
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        if result.returncode != 0 or not tmp_png.is_file():
            raise RuntimeError(f"chromium failed ({result.returncode}) on {html_path}: {result.stderr[-800:]}")
        fd, tmp = tempfile.mkstemp(dir=png_path.parent, prefix=f".{png_path.name}.", suffix=".tmp")
        os.close(fd)
        shutil.copyfile(tmp_png, tmp)
        os.replace(tmp, png_path)
    return png_path
