"""Headless Chromium for the live view's test and benchmark: Debian's chromium and
chromium-driver through selenium, with the flags a closed network and a root user need."""

from __future__ import annotations

import shutil
import tempfile
from typing import Any

__all__ = ["browser", "missing"]

FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader")


def missing() -> list[str]:
    """What is not installed of chromium, chromedriver and selenium."""
    out = [n for n in ("chromium", "chromedriver") if shutil.which(n) is None]
    try:
        import selenium  # noqa: F401
    except ImportError:
        out.append("selenium")
    return out


def browser(width: int = 1400, height: int = 900, *, console: bool = False) -> Any:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or "chromium"
    for flag in (*FLAGS, f"--window-size={width},{height}",
                 f"--user-data-dir={tempfile.mkdtemp(prefix='suitlink-chromium-')}"):
        opts.add_argument(flag)
    if console:
        opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(shutil.which("chromedriver") or "chromedriver"),
                            options=opts)
