"""The process IPOPT runs in (issue 23, section 4): glibc's malloc keeps freed memory (no mmap
per large block, no trim), set once, before a process's first recovery solve. MUMPS allocates
its work space afresh at every factorisation, and without this the kernel faulted it in again
each time: 906,000 page faults in one 159-iteration solve of stop 40's largest problem
(permissive, 3 s, 10 ms, 2.5 ms: 1200 nodes), 2,200 with it; two such solves side by side took
1.49x less time (`benchmarks/recovery_process.py`). Since stop 41 checks its knobs the study's
largest problem has 800 nodes, where the setting still takes a solve's faults from 30,890 to 3
(tests/test_recovery_process.py). On the 1 s problems of the first stage: 1.08x in one round,
within the machine's noise.

Not set, measured: CasADi's bundled OpenBLAS on one thread. On the largest problem it bought
1.31x alone and nothing on top of the malloc setting; the first stage took 35 % longer with it
(one round; there a worker left alone at the end of a sweep uses the second core for its BLAS).

The setting only changes where memory comes from: the iterates, and so the radii, are the same
bit for bit (the benchmark and tests/test_recovery_process.py compare them). Where glibc's
mallopt is missing (another libc) the process is left as it is.
"""
from __future__ import annotations

import ctypes
import ctypes.util

# glibc's mallopt parameters (malloc.h)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
KEEP_BYTES = 1 << 30      # blocks below this come from the heap, and this much free heap is kept
TOP_PAD_BYTES = 64 << 20  # the heap grows by at least this much at a time

_applied: dict | None = None


def tune() -> dict:
    """Apply the setting to this process (once; later calls return what the first did):
    {"malloc_keeps_memory": bool}."""
    global _applied
    if _applied is None:
        _applied = {"malloc_keeps_memory": _keep_memory()}
    return _applied


def _keep_memory() -> bool:
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        libc = None
    if libc is None or not hasattr(libc, "mallopt"):
        return False
    return all(libc.mallopt(k, v) == 1 for k, v in ((M_MMAP_THRESHOLD, KEEP_BYTES), (M_TRIM_THRESHOLD, KEEP_BYTES),
                                                     (M_TOP_PAD, TOP_PAD_BYTES)))
