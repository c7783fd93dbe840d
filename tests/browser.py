"""A page opened in Debian's headless Chromium, as a reader would see it."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest


def chromium() -> str:
    """The browser's path; skips the test (saying why) where there is none."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if browser is None:
        pytest.skip("no Chromium could be installed on this machine (.ci/run installs Debian's chromium); the page was not rendered")
    return browser


def open_page(page: Path, profile: Path) -> tuple[str, int, int, list]:
    """(DOM after load, images, images loaded, script errors) of ``page``, whose
    template writes its own self-check on <html> (data-images, data-errors)."""
    dom = subprocess.run([chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                          "--disable-background-networking", "--disable-component-update", "--disable-sync",
                          f"--user-data-dir={profile}", "--virtual-time-budget=5000", "--dump-dom", page.as_uri()],
                         capture_output=True, text=True, timeout=120).stdout
    head = re.search(r"<html[^>]*>", dom).group(0)
    images = int(re.search(r'data-images="(\d+)"', head).group(1))
    loaded = int(re.search(r'data-images-loaded="(\d+)"', head).group(1))
    errors = json.loads(re.search(r'data-errors="([^"]*)"', head).group(1).replace("&quot;", '"'))
    return dom, images, loaded, errors
