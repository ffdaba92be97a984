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


def _mapped(mode: str) -> str:
    done = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_a_large_temporary_after_a_larger_free_is_mapped_only_with_the_threshold_kept():
    assert _mapped("off") == "False"  # glibc's default: from the heap, a hole once freed
    assert _mapped("on") == "True"
