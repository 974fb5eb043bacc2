"""glibc's malloc, told to keep chunk-sized buffers instead of mapping and unmapping each one.

Every chunk of a recording is read into a new buffer (a few MB compressed) and decompressed into another
(MCAP chunks of the bench recordings: 4.6 MB), on loader threads, while the chunks before it are still in
use. glibc maps a request above its mmap threshold afresh and unmaps it on free; its threshold adapts
upwards, but with several such buffers freed from other threads a heap's free top often exceeds the trim
threshold that comes with it and is handed back, so the next chunks fault their pages in (and the kernel
zeroes them) again. Measured: reading the 30 s bench recording alone, 23 % of its CPU was kernel page
handling, 9 % with this (``perf``; what is left is mostly the read copy itself); the whole ``armpipe run``
of it, 106000 minor page faults against 65000; the 120 s one, about 6 % less CPU.

With the mmap threshold at glibc's largest (32 MiB) and the trim threshold at 64 MiB, freed buffers go back
to the heap they came from and the next chunks reuse them. The cost is memory kept mapped after a peak (at
most about the trim threshold per arena, until the process ends): peak RSS of the 30 s bench run 282 -> 318
MB, of the 120 s one the same.

A user who set glibc's malloc tunables (``GLIBC_TUNABLES`` with a ``glibc.malloc.`` entry, or the
``MALLOC_*_`` variables) keeps them: nothing is changed then, nor on a C library without ``mallopt``.
"""

from __future__ import annotations

import ctypes
import os
import sys

M_TRIM_THRESHOLD = -1  # glibc's malloc.h
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 << 20  # glibc's largest (HEAP_MAX_SIZE / 2 on 64-bit): chunks rarely exceed it
TRIM_THRESHOLD_BYTES = 64 << 20  # free memory at a heap's top kept for the next chunks

_USER_VARIABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_", "MALLOC_MMAP_MAX_")
_tuned: bool | None = None  # None: not tried yet in this process


def user_tuned(environ: dict[str, str] | os._Environ[str] = os.environ) -> bool:
    """Whether the environment sets glibc's malloc parameters itself."""
    return any(name in environ for name in _USER_VARIABLES) or "glibc.malloc." in environ.get("GLIBC_TUNABLES", "")


def keep_chunk_buffers() -> bool:
    """Tune glibc's malloc as the module says, once per process; True when it is tuned (now or before)."""
    global _tuned
    if _tuned is None:
        _tuned = _tune()
    return _tuned


def _tune() -> bool:
    if not sys.platform.startswith("linux") or user_tuned():
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library the interpreter runs on
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    # glibc returns 1 on success; musl's mallopt is a stub returning 0
    mmap_set = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
    return mmap_set and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
