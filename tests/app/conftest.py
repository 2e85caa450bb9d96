"""Playwright driving Debian's Chromium (never `playwright install`)."""

from __future__ import annotations

import shutil

import pytest
from browser_helpers import CHROMIUM_ARGS


@pytest.fixture
def browser():
    pytest.importorskip("playwright")
    if shutil.which("chromium") is None:
        pytest.skip("Debian chromium is not installed (make setup installs it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_ARGS)
        yield b
        b.close()
