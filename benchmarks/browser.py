"""Debian's headless Chromium driven by selenium: the browser of the label-page tests and the latency benchmark."""

from __future__ import annotations

import os
import shutil
import time
from typing import Any

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"


def find_browser() -> tuple[str, str] | None:
    """(chromium, chromedriver) paths, Debian's first, or None where either is missing."""
    chromium = CHROMIUM if os.path.exists(CHROMIUM) else shutil.which("chromium")
    driver = CHROMEDRIVER if os.path.exists(CHROMEDRIVER) else shutil.which("chromedriver")
    return (chromium, driver) if chromium and driver else None


def make_driver(width: int = 1040, height: int = 760) -> Any:
    """A headless Chromium of the window size given.

    :raises RuntimeError: naming the Debian packages when the browser or its driver is missing
    """
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    found = find_browser()
    if found is None:
        raise RuntimeError(
            "Debian's chromium and chromium-driver are not installed (apt-get install chromium chromium-driver)"
        )
    opts = Options()
    opts.binary_location = found[0]
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--mute-audio"):
        opts.add_argument(arg)
    opts.add_argument(f"--window-size={width},{height}")
    opts.add_argument("--autoplay-policy=no-user-gesture-required")
    return webdriver.Chrome(service=Service(found[1]), options=opts)


def wait_for(driver: Any, script: str, timeout: float = 60.0) -> Any:
    """Poll a JavaScript expression until it is truthy; return its value."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = driver.execute_script("return " + script)
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {script!r}; page: {driver.execute_script('return window.sb3cpl')}")
