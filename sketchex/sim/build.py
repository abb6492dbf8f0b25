"""Which build of a compiled step a run calls: the threaded one (both cores) or the serial one
(:class:`BuildPicker` for a run, :class:`EvaluationPace` for the drawing page's live simulation).

Both builds give the same numbers. Below a size the serial one always runs (starting threads
costs more than the work there). From that size on the run picks as it goes
(:class:`BuildPicker`): each build's seconds per step are kept (the mean of its last
``PACE_WINDOW`` calls but the slowest), the other build is tried for one call after
``PROBE_EVERY`` steps (then twice as long after each try, at most ``PROBE_MAX``), and the run
switches when the other is ``PACE_MARGIN`` faster: a busy core (threads wait for it) makes the
run go serial, an idle one brings the threads back.
"""

from __future__ import annotations

import collections
import statistics
import time

PROBE_EVERY = 300  # steps: how soon a run that picks its build tries the other one again (one call) ...
PROBE_MAX = 32000  # ... doubled after each try, up to this
PACE_WINDOW = 32  # a build's pace: the mean of its last this many calls but the slowest (the threads' stalls when the other core is taken count in full, one stray call does not)
PACE_WARMUP = 3  # a build's first calls start its threads and warm its caches: not its pace
PACE_MARGIN = 1.1  # the other build must be this much faster to switch
PROBE_STEPS = 10  # steps of a try of the other build, and of the first calls (whole frames: at least one)
PACE_CALL = 0.01  # seconds: a call's length, when the run picks its build
LIVE_PACE_WINDOW = 12  # calls: a build's pace is the mean seconds per energy evaluation of its last calls
LIVE_PACE_PROBE = 2.0  # seconds of stepping before the other build is tried again (doubled after each try it loses, at most LIVE_PACE_PROBE_MAX)
LIVE_PACE_PROBE_MAX = 32.0


def _pace_of(secs) -> float:
    """Seconds per step of a build from its recent calls: their mean without the slowest
    (plain Python: numpy's call overhead on 32 numbers is a few per cent of a small step)."""
    return (sum(secs) - max(secs)) / (len(secs) - 1) if len(secs) > 1 else secs[0]


class BuildPicker:
    """Calls ``module.<threaded>`` or ``module.<serial>`` (``(n_steps, model, state, rec) ->
    (steps made, ...)``; looked up at each call), always one of them or, with ``auto``, the
    faster as the run goes."""

    def __init__(self, module, threaded: str, serial: str, auto: bool):
        self._module, self._names = module, {True: threaded, False: serial}
        self.auto = auto
        self.threads = auto  # picking starts threaded
        self._pace = {True: None, False: None}  # recent seconds per step of the threaded and the serial build
        self._since_probe = 0
        self._probe_every = PROBE_EVERY
        self._calls = {True: 0, False: 0}

    def use(self, on: bool) -> None:
        """Always the threaded build (True) or always the serial one."""
        self.auto = False
        self.threads = bool(on)

    def call(self, n_steps: int, model, state, rec) -> tuple:
        """At most ``n_steps`` steps in one call of the build the picker is on (fewer when it
        tries the other, or times its calls: whole frames of ``rec.every`` steps)."""
        if not self.auto:
            return getattr(self._module, self._names[self.threads])(n_steps, model, state, rec)
        pace = self._pace
        probe = self._since_probe >= self._probe_every or pace[not self.threads] is None and pace[self.threads] is not None
        on = (not self.threads) if probe else self.threads
        # a try, a warm-up call, or before both builds have a pace: short; then calls of about
        # PACE_CALL seconds (a stalled build stalls for no longer), whole frames, at most what was asked
        timed = not probe and self._calls[on] >= PACE_WARMUP and pace[on] is not None and pace[not on] is not None
        frame = rec.every or 1
        n_steps = min(n_steps, max(frame, int(PACE_CALL / _pace_of(pace[on]) if timed else PROBE_STEPS) // frame * frame))
        t = time.perf_counter()
        out = getattr(self._module, self._names[on])(n_steps, model, state, rec)
        sec = (time.perf_counter() - t) / out[0]
        self._calls[on] += 1
        if self._calls[on] <= PACE_WARMUP:
            return out
        if probe or pace[on] is None:  # a probe's figure is fresh, the build's older ones stale
            pace[on] = collections.deque(maxlen=PACE_WINDOW)
        pace[on].append(sec)
        if probe:
            self._since_probe = 0
        self._since_probe += out[0]
        if pace[True] is not None and pace[False] is not None:
            now = self.threads
            if _pace_of(pace[now]) > PACE_MARGIN * _pace_of(pace[not now]):
                self.threads = not now
            if probe:  # tries get rarer: a try of the slow build costs, and so does a switch that does not last
                self._probe_every = min(2 * self._probe_every, PROBE_MAX)
        return out


class EvaluationPace:
    """Which build of fem's compiled step a live simulation runs (``draw/live.py``: its calls are
    as long as the page's frame asks, so it records calls rather than making them): the threaded one (both
    cores) is the faster on an idle machine, the serial one when other work holds a core (the
    page drawing the frames, other processes: the threads wait for each other at every pass).
    Each build's pace is its mean seconds per energy evaluation over its last
    ``LIVE_PACE_WINDOW`` calls (the mean: a stalled call counts, it holds the page's frame up); the other build is tried for ``LIVE_PACE_WINDOW // 2`` calls after
    ``LIVE_PACE_PROBE`` seconds of stepping, and taken when it is ``PACE_MARGIN`` faster. Both
    builds give the same numbers."""

    def __init__(self):
        self.now: bool | None = None  # the build it runs (True: threaded); None: not chosen yet
        self.secs = {True: collections.deque(maxlen=LIVE_PACE_WINDOW), False: collections.deque(maxlen=LIVE_PACE_WINDOW)}
        self.trying = 0  # calls of a try of the other build left
        self.probe_every = LIVE_PACE_PROBE
        self.since = 0.0  # seconds of stepping since the last try

    def build(self, threaded: bool) -> bool:
        """The build of the next call (``threaded``: the simulator's own, the first time)."""
        if self.now is None:
            self.now = threaded
        if self.trying:
            return not self.now
        if self.since >= self.probe_every or not self.secs[not self.now] and len(self.secs[self.now]) >= LIVE_PACE_WINDOW // 2:
            self.trying, self.since = LIVE_PACE_WINDOW // 2, 0.0
            self.secs[not self.now].clear()  # a try's figures are fresh, the older ones stale
            return not self.now
        return self.now

    def record(self, on: bool, seconds: float, evaluations: int) -> None:
        """A call of build ``on``: its seconds and the energy evaluations it made."""
        self.secs[on].append(seconds / max(1, evaluations))
        self.since += seconds
        if on != self.now:
            self.trying -= 1
            if self.trying == 0 and self.secs[self.now]:
                if statistics.fmean(self.secs[on]) * PACE_MARGIN < statistics.fmean(self.secs[self.now]):
                    self.now, self.probe_every = on, LIVE_PACE_PROBE
                else:
                    self.probe_every = min(2 * self.probe_every, LIVE_PACE_PROBE_MAX)
