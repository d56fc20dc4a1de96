"""The heap of a process that evaluates chunk after chunk (glibc's malloc)."""

from __future__ import annotations

import ctypes
import platform
import sys

__all__ = ["keep_heap"]

#: glibc's ``mallopt`` parameter ``M_TOP_PAD`` (``<malloc.h>``) and the pad :func:`keep_heap` sets
M_TOP_PAD = -2
HEAP_PAD_BYTES = 64 << 20
_heap_kept: bool | None = None


def keep_heap() -> bool:
    """Keep the freed heap of this process for the next chunk instead of returning it to the system (glibc).

    A chunk allocates and frees some 10 MB of temporaries; glibc trims the
    heap's free top back to the system after each, so the next chunk faults
    every page in again, zeroed by the kernel: about 2500 page faults and 4-5
    us of system time per sample (7 % of a chunk; measured with
    ``resource.getrusage``, chunks of 2048). ``mallopt(M_TOP_PAD, 64 MB)``
    keeps up to 64 MB of free heap when trimming and grows the heap by as
    much, so after the first chunk there are none; the peak resident memory
    is the same (the pages were in use at the chunk's peak anyway).

    Set once per process, by :func:`robustness.evaluate` (the entry of every
    sweep, worst-case search and study sweep), for the rest of the process:
    mallopt is process-wide, so a script that sweeps keeps up to 64 MB of
    free heap afterwards. Setting it also stops glibc adapting its mmap
    threshold (any ``mallopt`` of the thresholds or the pad does): blocks
    above the threshold are mapped afresh each time. Measured, that adds no
    faults: the sweep's chunks, the 1e6-sample summary (about 48 000 faults
    with the pad and without, pyarrow's own allocator) and the study take
    as long as before. Elsewhere than Linux with glibc it does nothing.

    Returns
    -------
    bool
        Whether the pad is set in this process.
    """
    global _heap_kept
    if _heap_kept is None:
        _heap_kept = False
        if sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc":
            try:
                mallopt = ctypes.CDLL(None).mallopt
            except (OSError, AttributeError):  # pragma: no cover - a glibc without mallopt
                return False
            mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
            _heap_kept = mallopt(M_TOP_PAD, HEAP_PAD_BYTES) == 1
    return _heap_kept
