"""SIGINT and SIGTERM as an exception, so a run can write what it holds before it exits.

Inside :func:`signals_raise`, the first SIGINT or SIGTERM raises :class:`~gtsam_rsvio.errors.Interrupted`
in the main thread (Python runs signal handlers between bytecodes, so a signal that arrives in
gtsam's C++ or a numba kernel is raised when that call returns; one that lands in a Python
callback of compiled code, e.g. numba's ``_numba_unpickle``, comes out wrapped in a
``SystemError``: :func:`interruption_in` finds it in the chain). Later signals are ignored until
the block ends, so the cleanup that writes the window and ``summary.json`` is not cut short. The
previous handlers come back when the block ends. Outside the main thread (a Dask worker
thread) signal handlers cannot be set: the block does nothing there.
"""

from __future__ import annotations

import contextlib
import signal
import threading

from gtsam_rsvio.errors import Interrupted

SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_raise(signums=SIGNALS):
    """Within the block, the first of ``signums`` raises :class:`Interrupted`; see the module."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in signums}
    raised = []

    def handler(signum, _frame):
        if not raised:
            raised.append(signum)
            raise Interrupted(signum)

    for s in signums:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def interruption_in(err: BaseException) -> Interrupted | None:
    """The :class:`Interrupted` ``err`` is or was raised from (its ``__cause__`` / ``__context__``
    chain), or None: a signal handled inside a callback of compiled code surfaces as the
    callback's ``SystemError`` with the interruption as its cause."""
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        if isinstance(e, Interrupted):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None
