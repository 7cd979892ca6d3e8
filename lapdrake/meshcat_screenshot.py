"""Looking at a Meshcat page as a person would: a headless Chromium screenshot, and a blank check.

Chromium renders Meshcat's WebGL in software (ANGLE on SwiftShader), in a fresh profile, with the
background networking it would otherwise start turned off (nothing leaves the machine). Its dbus
complaints on stderr are harmless.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile

import cv2
import numpy as np

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")


def find_chromium() -> str | None:
    """The Chromium executable, or None."""
    for candidate in CHROMIUM_CANDIDATES:
        found = shutil.which(candidate) if not os.path.isabs(candidate) else (
            candidate if os.access(candidate, os.X_OK) else None)
        if found:
            return found
    return None


def chromium_command(chromium: str, url: str, out_png: str, user_data_dir: str, wait_ms: int,
                     width: int, height: int) -> list[str]:
    return [
        chromium, "--headless", "--no-sandbox",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run", "--disable-quic", f"--user-data-dir={user_data_dir}",
        "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        f"--window-size={width},{height}", f"--virtual-time-budget={int(wait_ms)}",
        f"--screenshot={out_png}", url,
    ]


def screenshot(url: str, out_png: str | os.PathLike, wait_ms: int = 8000, width: int = 800,
               height: int = 600, timeout_s: float = 60.0, chromium: str | None = None) -> str:
    """Saves a PNG of the page at `url` after `wait_ms` of (virtual) page time; returns its path.

    Raises FileNotFoundError when no Chromium is installed, RuntimeError when it writes no image.
    """
    chromium = chromium or find_chromium()
    if chromium is None:
        raise FileNotFoundError("no Chromium found (apt-get install -y chromium)")
    out_png = os.path.abspath(os.fspath(out_png))
    if os.path.exists(out_png):
        os.remove(out_png)
    with tempfile.TemporaryDirectory(prefix="lapdrake-chromium-") as profile:
        result = subprocess.run(
            chromium_command(chromium, url, out_png, profile, wait_ms, width, height),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=timeout_s)
    if not os.path.exists(out_png):
        raise RuntimeError(f"chromium wrote no screenshot (exit {result.returncode}): "
                           f"{result.stderr.strip()[-2000:]}")
    return out_png


def is_blank(png: str | os.PathLike | np.ndarray, std_threshold: float = 3.0) -> bool:
    """True when the image is (nearly) one colour: the standard deviation of its grey levels (0..255)
    is below `std_threshold`. A page whose WebGL failed is flat white or black."""
    image = png if isinstance(png, np.ndarray) else cv2.imread(os.fspath(png), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"cannot read image {png}")
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return float(grey.std()) < std_threshold
