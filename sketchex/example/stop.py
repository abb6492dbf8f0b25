"""A stroke's work, stopped from outside: cancelled, or over its time limit.

The pipeline is cooperative: :class:`Stop` is looked at between stages (every
``pipeline.Timer`` tick), between the repair's sweeps (its ``flag`` is read by the
compiled sweeps, which let go of the GIL so the canceller can set it) and between the
untangling's rounds; a stopped stroke raises :class:`Stopped` at the next look.
"""

from __future__ import annotations

import threading

import numpy as np


class Stopped(Exception):
    """The stroke was stopped before its example was made; ``str()`` says why."""


class Stop:
    """A stroke's stop: ``cancel(reason)`` from any thread; ``seconds`` (None: no limit)
    after it is made (or after :meth:`limit`), it cancels itself ("over its time limit").

    ``flag (1,) int64`` is what the compiled kernels read (nonzero: stop). Use as a context
    manager (or call :meth:`close`) so the limit's timer thread ends with the stroke.
    """

    def __init__(self, seconds: float | None = None):
        self.flag = np.zeros(1, np.int64)
        self.reason: str | None = None
        self._timer = None
        if seconds is not None:
            self.limit(seconds)

    def limit(self, seconds: float) -> None:
        """Cancel ``seconds`` from now ("over its time limit"), unless closed first (at
        once for ``seconds <= 0``)."""
        self.close()
        if seconds <= 0:
            return self.cancel(f"over its time limit of {seconds:g} s")
        self._timer = threading.Timer(max(float(seconds), 0.0), self.cancel, args=(f"over its time limit of {seconds:g} s",))
        self._timer.daemon = True
        self._timer.start()

    def cancel(self, reason: str = "cancelled") -> None:
        if self.reason is None:
            self.reason = reason
        self.flag[0] = 1

    @property
    def stopped(self) -> bool:
        return bool(self.flag[0])

    def check(self) -> None:
        """Raise :class:`Stopped` if the stroke is stopped."""
        if self.flag[0]:
            raise Stopped(self.reason or "cancelled")

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()

    def __enter__(self) -> "Stop":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


NEVER = np.zeros(1, np.int64)  # the flag of work no one stops (never set)


def flag_of(stop: Stop | None) -> np.ndarray:
    """The kernels' flag of ``stop`` (a flag never set for None)."""
    return NEVER if stop is None else stop.flag
