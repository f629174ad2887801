"""The daemon's glibc heap settings (issue 6 soak: memory flat): a cap on malloc arenas and a
trim after each cycle. Both are no-ops off glibc."""

import ctypes.util
import platform

import pytest

from prosumer_daemon.runtime import memory as app

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"


@pytest.mark.skipif(not GLIBC, reason="glibc only")
def test_arena_cap_is_accepted_and_trim_runs():
    assert ctypes.util.find_library("c")
    assert app.cap_arenas(2) is True  # mallopt returns 1 when it takes the value
    app.trim_heap()  # returns memory to the OS; must not raise
