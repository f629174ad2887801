"""A real headless browser for the status page tests: Debian's ``chromium`` (``.ci/run`` installs
it). Without one the tests skip locally but fail when ``CI=true`` (like PostgreSQL in
``tests/support/sql.py``). The driver itself is ``tools/status_screenshot.py`` (the README's
screenshot command), loaded here as a module."""

from __future__ import annotations

import importlib.util
import os
import sys

import pytest

from tests.support import ROOT


def status_tool():
    """``tools/status_screenshot.py`` as a module (its ``Sandbox``, ``browse``, ``chromium``)."""
    name = "status_screenshot_tool"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / "status_screenshot.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def require_chromium() -> str:
    """The browser's path, or skip (locally) / fail (CI=true) when there is none."""
    exe = status_tool().chromium()
    if exe:
        return exe
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail("CI=true but chromium is not installed: .ci/run installs it with "
                    "apt-get install chromium (a missing browser is a failure in CI)")
    pytest.skip("chromium not installed (apt-get install chromium)")
    return ""
