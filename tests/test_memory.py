"""hexapod_ros.memory: the manager's process keeps glibc's large blocks mapped, so the fits' big
temporaries go back to the system when freed instead of staying as holes in the heap."""
from __future__ import annotations

import subprocess
import sys

PROBE = r"""
import ctypes, sys
import numpy as np
from hexapod_ros.memory import keep_large_blocks_mapped

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
if sys.argv[1] == "on":
    assert keep_large_blocks_mapped()
big = np.ones(4_000_000)  # 32 MB, mapped, then freed: glibc raises its threshold to its size
del big
temporary = np.ones(2_000_000)  # 16 MB: mapped again only with the threshold kept
print(libc.mallinfo2().hblkhd >= temporary.nbytes)
"""


def _run(probe: str, mode: str) -> str:
    """What `probe` prints, run in an interpreter of its own with argv[1] = `mode`."""
    done = subprocess.run([sys.executable, "-c", probe, mode], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_a_large_temporary_after_a_larger_free_is_mapped_only_with_the_threshold_kept():
    assert _run(PROBE, "off") == "False"  # glibc's default: from the heap, a hole once freed
    assert _run(PROBE, "on") == "True"


FREEZE_PROBE = r"""
import gc, sys, weakref
from hexapod_ros.memory import freeze_startup_objects

class Node:  # stands in for what a process builds at start-up
    pass

built = [Node() for _ in range(50_000)]
if sys.argv[1] == "on":
    assert freeze_startup_objects() >= len(built)
tracked = len(gc.get_objects())  # what a full collection walks: the frozen ones are not among them
freed = []
probe = weakref.ref(built[0], lambda _: freed.append(True))
del built  # reference counting still frees a frozen object
print(tracked < 50_000, bool(freed))
"""


def test_a_full_collection_after_the_freeze_does_not_walk_the_start_up_objects_which_are_still_freed():
    assert _run(FREEZE_PROBE, "off") == "False True"
    assert _run(FREEZE_PROBE, "on") == "True True"


RELEASE_PROBE = r"""
import ctypes, sys
from hexapod_ros.memory import release_free_memory

def resident() -> int:  # [bytes]
    import os
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

blocks = [ctypes.create_string_buffer(2000) for _ in range(60_000)]  # ~120 MB from the heap
kept = blocks[::200]  # one in 200 kept: the heap cannot shrink from its top, the holes stay resident
del blocks
before = resident()
if sys.argv[1] == "on":
    assert release_free_memory()
print(before - resident() > 50_000_000)
"""


def test_the_free_memory_inside_the_heap_goes_back_to_the_system_only_when_released():
    assert _run(RELEASE_PROBE, "off") == "False"  # glibc's free keeps the holes between live blocks resident
    assert _run(RELEASE_PROBE, "on") == "True"
