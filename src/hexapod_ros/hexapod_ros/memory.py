"""Memory settings of the processes that run for days (the surface's manager, sectors, recorder,
simulators).

glibc's malloc serves a block above its mmap threshold (128 KiB at start) from mmap and returns
it to the system when it is freed, but every such free raises the threshold to the block's size
(up to 32 MiB). The manager's fits make and drop numpy temporaries of a few MB at each update, so
after the first ones they come from the heap, and the holes they leave stay with the process: in
a soak the manager's resident memory grew ~9 MB a minute while the memory in use grew ~2 MB
(mallinfo2: the allocator's free memory went from 11 to 78 MB in 4 minutes, and malloc_trim gave
back 28 MB). Fixing the threshold keeps the large temporaries mapped and returned at free.

Python's cyclic garbage collector: a full (oldest-generation) collection walks every object the
collector tracks, and what a node builds at start-up (messages, publishers, the kinematics and
the model, ~80,000 objects in a sector) is most of them and lives as long as the process. A full
collection stops the interpreter for as long as the walk takes: 52-62 ms in a sector of the
default surface at 10 Hz, 143-192 ms in its recorder (gc.callbacks, a 6-elevation sweep, this
2-core machine), against a control period of 100 ms. `freeze_startup_objects` moves what exists once a
process is up into the collector's permanent generation (gc.freeze), so later collections walk
only what came since. Reference counting still frees those objects; only a reference cycle
among them would never be collected, which for objects that live as long as the process is no
loss.

What the allocator holds free stays resident too: the recorder's backlog (messages waiting while
it is behind) and the manager's fits leave free blocks scattered through glibc's heaps, which
`free` does not give back unless they sit at a heap's top. `release_free_memory_every` runs
glibc's malloc_trim(0) in a thread of its own, which returns the free pages of every heap to
the system, so that resident memory follows the memory in use.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import sys
import threading
from functools import lru_cache

M_MMAP_THRESHOLD = -3  # glibc <malloc.h>
LARGE_BLOCK = 128 * 1024  # [bytes] glibc's own initial threshold
#: [s] between two releases of the allocator's free memory in the manager's and the recorder's
#: processes (a release took 7 ms with 120 MB of holes to return, 0.2-1.4 ms with none, beside a
#: CI run on this machine)
RELEASE_PERIOD = 30.0


@lru_cache(maxsize=1)
def _libc():  # find_library runs ldconfig: once per process
    name = ctypes.util.find_library("c")
    if not name:
        return None
    try:
        return ctypes.CDLL(name)
    except OSError:
        return None


def keep_large_blocks_mapped(threshold: int = LARGE_BLOCK) -> bool:
    """Fix glibc's mmap threshold at `threshold` bytes (no dynamic raise) for this process; False
    where that cannot be done (not glibc), and nothing changes."""
    mallopt = getattr(_libc(), "mallopt", None)
    if mallopt is None:
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return mallopt(M_MMAP_THRESHOLD, int(threshold)) == 1


def freeze_startup_objects() -> int:
    """Collect once, then keep every object that exists now out of later collections (see the
    module text); the number of objects frozen. Call it once a process is up (and again after
    a phase that built many long-lived objects, e.g. a recorder's subscriptions)."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class _Mallinfo2(ctypes.Structure):  # glibc <malloc.h> struct mallinfo2 (glibc >= 2.33)
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]


def allocator_usage() -> dict | None:
    """What this process's memory is, for a soak that asks why a resident size grew [bytes]:
    glibc's blocks in use (heap and mmapped), its free memory held in the heaps, and Python's
    object allocator's blocks (a count). None where glibc has no mallinfo2."""
    mallinfo2 = getattr(_libc(), "mallinfo2", None)
    if mallinfo2 is None:
        return None
    mallinfo2.restype = _Mallinfo2
    info = mallinfo2()
    return {"malloc_in_use": info.uordblks + info.hblkhd, "malloc_free_held": info.fordblks,
            "malloc_heap": info.arena, "python_blocks": sys.getallocatedblocks()}


def release_free_memory() -> bool:
    """Give the free pages of every glibc heap back to the system (malloc_trim(0)); False where
    there is no glibc, True if any memory went back."""
    trim = getattr(_libc(), "malloc_trim", None)
    if trim is None:
        return False
    trim.argtypes = (ctypes.c_size_t,)
    trim.restype = ctypes.c_int
    return trim(0) == 1


def release_free_memory_every(period: float = RELEASE_PERIOD) -> threading.Event:
    """`release_free_memory` every `period` [s] in a daemon thread, until the returned event is
    set. For processes whose control loops tolerate the allocator's lock for a few ms (the
    manager, the recorder), not a sector's control step."""
    stop = threading.Event()

    def run() -> None:
        while not stop.wait(period):
            release_free_memory()

    threading.Thread(target=run, name="release-free-memory", daemon=True).start()
    return stop
