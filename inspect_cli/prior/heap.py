"""glibc heap tuning for the fusion loop: a speed hint that never raises."""

from __future__ import annotations

import functools
import logging
import os
import sys

log = logging.getLogger(__package__)  # inspect_cli.prior, as before the package was split


@functools.cache
def keep_heap() -> bool:
    """Ask glibc to keep freed memory instead of returning it to the OS after every window.

    Each window allocates a few dozen temporaries of a few MB; with glibc's default trim threshold
    every one of them is a fresh mmap whose pages fault in on first touch, which took more than half
    of the fusion time (docs/prior.md, "Heap", for the measured effect). Process-wide and harmless
    apart from the process holding on to up to 256 MB of freed heap; set INSPECT_NO_MALLOPT=1 to skip
    it. Anything but glibc (musl, macOS, Windows, no ctypes) keeps its defaults: this never raises.
    Returns True when the thresholds were set. Only the first call tries (the answer is cached;
    ``keep_heap.cache_clear()`` makes the next call try again).
    """
    if os.environ.get("INSPECT_NO_MALLOPT") or not sys.platform.startswith("linux"):
        return False
    try:
        # glibc answers CS_GNU_LIBC_VERSION; musl and others raise ValueError/OSError or return None.
        if not (os.confstr("CS_GNU_LIBC_VERSION") or "").startswith("glibc"):
            return False
        import ctypes  # not in every Python build: only needed here

        libc = ctypes.CDLL(None)  # the C library this process already runs on
        mallopt = libc.mallopt
        mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        mallopt.restype = ctypes.c_int
        ok = mallopt(-1, 256 << 20) == 1  # M_TRIM_THRESHOLD; mallopt returns 1 on success
        ok &= mallopt(-3, 32 << 20) == 1  # M_MMAP_THRESHOLD (glibc's maximum on 64-bit)
    except Exception as err:  # noqa: BLE001 -- a tuning hint: never let it stop the fusion
        log.debug("mallopt skipped: %s", err)
        return False
    return bool(ok)
