"""Which build of a compiled step runs (``sim.build``): the live simulation's pace by seconds
per energy evaluation. (The run's picker, BuildPicker, is tested through the simulator in
test_shape_matching.py: it makes the calls it times.)"""

from sketchex.sim.build import LIVE_PACE_PROBE, LIVE_PACE_WINDOW, EvaluationPace


def _calls(pace, cost, n, evaluations=10):
    """``n`` calls, each costing ``cost[build]`` seconds per evaluation; the builds run."""
    ran = []
    for _ in range(n):
        on = pace.build(True)
        pace.record(on, cost[on] * evaluations, evaluations)
        ran.append(on)
    return ran


def test_the_live_pace_tries_the_other_build_and_takes_it_when_faster():
    """It starts on the simulator's own build; once it has half a window of that build's
    figures it tries the other for half a window, and keeps the faster by PACE_MARGIN; a busy
    core (threads slow) sends it serial, and after LIVE_PACE_PROBE seconds of stepping it tries
    the threads again and takes them back when the core is free."""
    pace = EvaluationPace()
    cost = {True: 0.010, False: 0.002}  # the other core is busy: threads five times slower
    ran = _calls(pace, cost, LIVE_PACE_WINDOW)
    half = LIVE_PACE_WINDOW // 2
    assert ran[:half] == [True] * half and ran[half:] == [False] * half  # own build, then a try
    assert pace.now is False
    cost = {True: 0.001, False: 0.002}  # the core is free again
    ran = _calls(pace, cost, int(LIVE_PACE_PROBE / (cost[False] * 10)) + LIVE_PACE_WINDOW)
    assert True in ran and pace.now is True


def test_the_live_pace_keeps_its_build_when_the_other_is_not_faster_and_tries_less_often():
    """A try that loses leaves the build as it was and doubles the time to the next try."""
    pace = EvaluationPace()
    cost = {True: 0.001, False: 0.00105}  # within PACE_MARGIN: no switch
    _calls(pace, cost, LIVE_PACE_WINDOW)
    assert pace.now is True and pace.probe_every == 2 * LIVE_PACE_PROBE
