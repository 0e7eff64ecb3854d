"""The process IPOPT runs in (issue 23, section 4): two settings of the process, made once,
before its first recovery solve, that cut a large recovery NLP's wall time without touching its
numbers (`benchmarks/recovery_process.py`):

- CasADi's bundled OpenBLAS on one thread: on its own it spins a second thread per process that
  competes with the other worker for the second core (a solve at 3 s, 10 ms, 2.5 ms used 1.9
  cores' time for 1 core's work);
- glibc's malloc keeps freed memory (no mmap per large block, no trim): MUMPS allocates its
  work space afresh at every factorisation, and each time the kernel faulted it in again
  (900,000 page faults in one 159-iteration solve of that problem).

Both only change where work and memory go: the iterates, and so the radii, are the same bit for
bit (the benchmark and tests/test_recovery_process.py compare them). Where a library or
function is missing (another libc, another CasADi build) that setting is left as it is.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os

# glibc's mallopt parameters (malloc.h)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
KEEP_BYTES = 1 << 30      # blocks below this come from the heap, and this much free heap is kept
TOP_PAD_BYTES = 64 << 20  # the heap grows by at least this much at a time

_applied: dict | None = None


def tune() -> dict:
    """Apply both settings to this process (once; later calls return what the first did):
    {"openblas_threads": 1 or None (not found), "malloc_keeps_memory": bool}."""
    global _applied
    if _applied is None:
        _applied = {"openblas_threads": _one_blas_thread(), "malloc_keeps_memory": _keep_memory()}
    return _applied


def _one_blas_thread():
    import casadi

    for path in sorted(glob.glob(os.path.join(os.path.dirname(casadi.__file__), "libcasadi-tp-openblas.*"))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        if hasattr(lib, "openblas_set_num_threads"):
            lib.openblas_set_num_threads(1)
            return int(lib.openblas_get_num_threads())
    return None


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
