"""Cooperative cancellation: one flag that the kernels read and a deadline or a caller sets.

A :class:`CancelToken` holds a one-byte numpy array.  Long-running kernels (the exact
window search) take that array and look at it every few hundred windows; Python loops
(a matrix's pairs, a plan's legs) call :meth:`CancelToken.check`.  The token is set
either by :meth:`CancelToken.cancel` (a job deleted, a request given up) or, when it
has a deadline, by a timer at that moment, so a kernel that cannot read the clock
still stops within a fraction of a second of its deadline.

The token of the running computation is found with :func:`current`: the caller opens
a :func:`scope` round the computation, and the code that starts threads of its own
(a matrix spreading its pairs) hands the token on explicitly.  Without a scope,
:func:`current` answers a token that is never set, so the planner works unchanged
when nothing asked for cancellation.

Examples
--------
>>> token = CancelToken()
>>> with scope(token):
...     current() is token
True
>>> token.cancel()
>>> token.cancelled, int(token.flag[0])
(True, 1)
"""

from __future__ import annotations

import contextvars
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
from numpy.typing import NDArray

from planner.errors import Cancelled, SolveTimeout

__all__ = ["CancelToken", "current", "scope"]

_NOT_SET = 0
_CANCELLED = 1
_EXPIRED = 2


class CancelToken:
    """A cancellation flag shared by Python code and compiled kernels.

    Parameters
    ----------
    deadline : float, optional
        ``time.monotonic()`` value at which the token sets itself (as expired).
    """

    def __init__(self, deadline: float | None = None) -> None:
        self.flag: NDArray[np.int8] = np.zeros(1, dtype=np.int8)
        self.deadline = deadline
        self._timer: threading.Timer | None = None
        self._children: list[CancelToken] = []
        self._lock = threading.Lock()
        if deadline is not None:
            self._timer = threading.Timer(max(0.0, deadline - time.monotonic()), self._expire)
            self._timer.daemon = True
            self._timer.start()

    @property
    def cancelled(self) -> bool:
        """True once the token is set (cancelled or past its deadline)."""
        return bool(self.flag[0] != _NOT_SET) or (
            self.deadline is not None and time.monotonic() > self.deadline)

    def child(self, deadline: float | None = None) -> CancelToken:
        """A token set when this one is, or at ``deadline`` if that comes first."""
        if self.deadline is not None:
            deadline = self.deadline if deadline is None else min(deadline, self.deadline)
        token = CancelToken(deadline)
        with self._lock:
            self._children.append(token)
        if self.flag[0] != _NOT_SET:
            token._set(int(self.flag[0]))
        return token

    def cancel(self) -> None:
        """Ask every computation holding this token (or a child of it) to stop."""
        self._set(_CANCELLED)

    def check(self) -> None:
        """Raise :class:`SolveTimeout` past the deadline, :class:`Cancelled` when cancelled."""
        if not self.cancelled:
            return
        if self.flag[0] == _CANCELLED:
            raise Cancelled("the computation was cancelled")
        self.flag[0] = _EXPIRED
        raise SolveTimeout("the computation did not finish within its time bound")

    def close(self) -> None:
        """Release the deadline timer (the computation has finished)."""
        self._stop_timer()
        with self._lock:
            children, self._children = self._children, []
        for token in children:
            token.close()

    def _expire(self) -> None:
        self._set(_EXPIRED)

    def _set(self, state: int) -> None:
        if self.flag[0] == _NOT_SET:
            self.flag[0] = state
        self._stop_timer()
        with self._lock:
            children = list(self._children)
        for token in children:
            token._set(state)

    def _stop_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None


_NEVER = CancelToken()
_current: contextvars.ContextVar[CancelToken] = contextvars.ContextVar("surfplan_cancel",
                                                                        default=_NEVER)


def current() -> CancelToken:
    """The token of the running computation (a token never set when no scope is open)."""
    return _current.get()


@contextmanager
def scope(token: CancelToken) -> Iterator[CancelToken]:
    """Make ``token`` the :func:`current` one inside the ``with`` block."""
    reset = _current.set(token)
    try:
        yield token
    finally:
        _current.reset(reset)
