"""The process's malloc setting for LiDAR simulation: a memory policy of the whole process, not part of the
simulation (it changes no result, only where the memory comes from)."""

from __future__ import annotations

import ctypes

# glibc's mallopt parameters (malloc.h) and the largest mmap threshold it accepts on 64-bit (HEAP_MAX_SIZE / 2).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_MAX = 32 << 20
_TRIM_THRESHOLD = 256 << 20


def keep_freed_memory() -> bool:
    """Have glibc's malloc keep freed memory for reuse, for the whole process: arrays up to 32 MiB come from the
    heap (not from a fresh mmap each time) and the heap is not handed back to the OS until 256 MiB lie free
    at its top.

    A LiDAR frame allocates and frees some 30 MB of numpy temporaries. With glibc's adaptive defaults, whether
    those pages go back to the OS after every frame (and fault in again, one 4 KiB page at a time, on the
    next) depends on the heap's layout: processes running the same code took 37 or 53 ms of CPU a frame, 0 or
    4,700 page faults. The build (``priordrive bench build``) and ``bench/lidar_speed.py`` call this first; it
    changes no result, only where the memory comes from. Returns False where the C library is not glibc
    (nothing set)."""
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX)) & bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD))
