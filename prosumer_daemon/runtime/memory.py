"""glibc heap tuning for the long-running process (a no-op on other C libraries).

``cap_arenas`` before the first worker thread, ``trim_heap`` after every cycle: the cycle's worker
threads leave freed memory in per-thread arenas that a daemon running for months would keep.
"""

from __future__ import annotations


def _libc():
    """glibc through ctypes, or None (another C library, or none found)."""
    global _LIBC
    if _LIBC is None:
        import ctypes
        import ctypes.util

        try:
            lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _LIBC = lib if hasattr(lib, "malloc_trim") and hasattr(lib, "mallopt") else False
        except OSError:
            _LIBC = False
    return _LIBC or None


_LIBC = None
M_ARENA_MAX = -8  # glibc's mallopt parameter


def trim_heap() -> None:
    """Give freed heap memory back to the OS after a cycle (glibc ``malloc_trim``; a no-op
    elsewhere). The cycle's worker threads (historian read, forecasts, solve, audit) leave freed
    memory in glibc's per-thread arenas, which a daemon running for months would otherwise keep."""
    if (lib := _libc()) is not None:
        lib.malloc_trim(0)


def cap_arenas(n: int = 2) -> bool:
    """At most ``n`` glibc malloc arenas from now on (``MALLOC_ARENA_MAX``; a no-op elsewhere,
    False). Each worker thread otherwise may get an arena of its own, and every new one raises
    the process's resident memory by a step that stays; call before the first worker thread."""
    lib = _libc()
    return lib is not None and bool(lib.mallopt(M_ARENA_MAX, n))
