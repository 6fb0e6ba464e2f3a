"""Keep a long run's resident memory flat under glibc's allocator, at a price in speed only where asked.

PyTorch allocates CPU tensors with ``posix_memalign`` (64-byte alignment). Before glibc 2.38, an aligned
request is served by carving a slightly larger block out of the heap, so the block a freed tensor leaves
behind is a little too small for the next tensor of the same size, and the heap creeps upwards with free
holes in it: in a SIAC soak run the bytes in use stayed at 132 MiB while the free bytes inside the heap grew
by about 25 MiB per 100,000 samplings (docs/reliability.md, "Soak"). Two settings hold it back:

* :func:`release_free_heap` hands the whole free pages inside the heap back to the system
  (``malloc_trim(0)``); the training session calls it once per round, and it runs at most once every
  :data:`RELEASE_INTERVAL_S` seconds, because a trim of a large heap takes milliseconds and a round of SAC's
  zoo presets is a single sampling. Alone (released after every round), it held the heap's growth to
  about 3 MiB per 100,000 samplings in heap readings.
* :func:`tune_for_long_runs` fixes glibc's mmap threshold at 128 KiB, its initial value. glibc raises
  the threshold every time a large block is freed (up to 32 MiB), which moves the update's large temporaries
  into the fragmenting heap; fixed, they stay in their own mappings, and with the release a 1,000,000-sampling
  soak stayed flat (+0.2 MiB per 100,000). But then every tensor of 128 KiB or more is mapped, zeroed and
  unmapped by the kernel each time it is made: SB3's SAC with the zoo's 400-300 networks and batches of 256
  took 1.58 times the CPU time per sampling, SIAC 1.17 times (docs/performance.md).

The environment variable ``SIAC_MALLOC_TUNING`` chooses: ``trim`` (the default) the release alone, ``flat``
(or ``1``) both, ``0`` neither. Nothing is done outside glibc.
"""

from __future__ import annotations

import ctypes
import functools
import math
import os
import platform
import time

from .errors import ConfigError

TUNING_VARIABLE = "SIAC_MALLOC_TUNING"
"""``trim`` (default): release the heap's free pages once a round; ``flat`` (or ``1``): also fix the mmap
threshold; ``0``: leave glibc's allocator as it is."""
MODES = {"trim": "trim", "flat": "flat", "1": "flat", "0": "off"}
MMAP_THRESHOLD_BYTES = 128 * 1024
"""Blocks of at least this size get their own mapping (glibc's initial threshold, kept from moving)."""
RELEASE_INTERVAL_S = 5.0
"""The shortest wall time between two releases of the heap's free pages."""
_M_MMAP_THRESHOLD = -3  # mallopt's parameter number, from glibc's malloc.h
_last_release = -math.inf


class HeapInfo(ctypes.Structure):
    """glibc's ``struct mallinfo2`` (glibc 2.33 and later): ``arena`` is the heap's size, ``uordblks`` its
    bytes in use, ``fordblks`` the free bytes inside it and ``hblkhd`` the bytes in blocks of their own
    mapping."""

    _fields_ = [(name, ctypes.c_size_t) for name in
                "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost".split()]


@functools.cache
def _glibc() -> ctypes.CDLL | None:
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")  # glibc's soname on x86-64 and AArch64; elsewhere no tuning
        libc.mallopt.argtypes, libc.mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
        libc.malloc_trim.argtypes, libc.malloc_trim.restype = [ctypes.c_size_t], ctypes.c_int
        if hasattr(libc, "mallinfo2"):  # glibc 2.33 and later
            libc.mallinfo2.restype = HeapInfo
    except (OSError, AttributeError):
        return None
    return libc


def heap_info() -> HeapInfo | None:
    """glibc's reading of its heap now (``mallinfo2``); None outside glibc or before 2.33."""
    libc = _glibc()
    return None if libc is None or not hasattr(libc, "mallinfo2") else libc.mallinfo2()


def mode() -> str:
    """The tuning this process asks for: ``trim``, ``flat`` or ``off`` (``SIAC_MALLOC_TUNING``; ``off``
    outside glibc)."""
    value = os.environ.get(TUNING_VARIABLE, "trim").strip().lower()
    if value not in MODES:
        raise ConfigError(f"{TUNING_VARIABLE} must be trim, flat or 0, got {value!r}")
    return MODES[value] if _glibc() is not None else "off"


def enabled() -> bool:
    """Whether any tuning applies in this process: glibc, and not switched off by ``SIAC_MALLOC_TUNING=0``."""
    return mode() != "off"


def set_mmap_threshold(nbytes: int) -> bool:
    """Fix glibc's mmap threshold at ``nbytes`` (which also stops glibc from moving it), whatever
    ``SIAC_MALLOC_TUNING`` says; whether it was set (False outside glibc)."""
    libc = _glibc()
    return libc is not None and libc.mallopt(_M_MMAP_THRESHOLD, nbytes) == 1


@functools.cache
def tune_for_long_runs() -> bool:
    """Under ``SIAC_MALLOC_TUNING=flat``, fix glibc's mmap threshold at :data:`MMAP_THRESHOLD_BYTES` (once per
    process); whether it was set."""
    return mode() == "flat" and set_mmap_threshold(MMAP_THRESHOLD_BYTES)


def release_free_heap(now: float | None = None) -> bool:
    """Return the free pages inside glibc's heap to the system, unless the last release was less than
    :data:`RELEASE_INTERVAL_S` seconds ago (``now``: a ``time.monotonic()`` reading); whether it ran."""
    global _last_release
    now = time.monotonic() if now is None else now
    if not enabled() or now - _last_release < RELEASE_INTERVAL_S:
        return False
    _last_release = now
    _glibc().malloc_trim(0)
    return True
