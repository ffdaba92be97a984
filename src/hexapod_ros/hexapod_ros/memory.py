"""Memory settings of the processes that run for days (the surface manager's).

glibc's malloc serves a block above its mmap threshold (128 KiB at start) from mmap and returns
it to the system when it is freed, but every such free raises the threshold to the block's size
(up to 32 MiB). The manager's fits make and drop numpy temporaries of a few MB at each update, so
after the first ones they come from the heap, and the holes they leave stay with the process: in
a soak the manager's resident memory grew ~9 MB a minute while the memory in use grew ~2 MB
(mallinfo2: the allocator's free memory went from 11 to 78 MB in 4 minutes, and malloc_trim gave
back 28 MB). Fixing the threshold keeps the large temporaries mapped and returned at free.
"""
from __future__ import annotations

import ctypes
import ctypes.util

M_MMAP_THRESHOLD = -3  # glibc <malloc.h>
LARGE_BLOCK = 128 * 1024  # [bytes] glibc's own initial threshold


def keep_large_blocks_mapped(threshold: int = LARGE_BLOCK) -> bool:
    """Fix glibc's mmap threshold at `threshold` bytes (no dynamic raise) for this process; False
    where that cannot be done (not glibc), and nothing changes."""
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return mallopt(M_MMAP_THRESHOLD, int(threshold)) == 1
