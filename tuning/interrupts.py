"""Ctrl-C during an IPOPT solve reaches the caller instead of ending one start.

CasADi checks for an interrupt between IPOPT's iterations, stops the solve and
returns normally, with IPOPT's status ``NonIpopt_Exception_Thrown``: the status
a failed evaluation gives, which the tuners count as one failed start before
going on to the next. So a Ctrl-C during tuning was lost (measured: a study
interrupted in its tune stage ran on to its report and exited 0).
:func:`solve` makes the call with a SIGINT handler that notes the signal and
then does what the handler it replaces does (Python's raises
KeyboardInterrupt, which is what makes CasADi stop the solve), and raises
KeyboardInterrupt once the call has returned.
"""

from __future__ import annotations

import signal
import threading
from typing import Any, Callable

__all__ = ["solve"]


def solve(solver: Callable[..., Any], **kw: Any) -> Any:
    """``solver(**kw)``, raising KeyboardInterrupt afterwards if SIGINT arrived during it.

    Only in the main thread (the one Python delivers signals to) and when
    SIGINT has a Python handler; otherwise the plain call.

    Parameters
    ----------
    solver : callable
        A CasADi ``nlpsol`` function (any callable).
    **kw
        Its arguments (``x0``, ``p``, bounds).
    """
    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or not callable(previous):
        return solver(**kw)
    caught: list[int] = []

    def note(signum, frame):
        caught.append(signum)
        previous(signum, frame)

    signal.signal(signal.SIGINT, note)
    try:
        out = solver(**kw)
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt("interrupted during an IPOPT solve")
    return out
