"""Example-based shape matching (Koyama et al. 2012).

    params.py          the simulation's parameters (one source; no numba)
    rotations.py       polar rotations of 3x3 maps (numpy reference)
    shape_matching.py  clusters, examples, weights, goals and the numpy reference step
    _step_kernels.py   the fused compiled step (one bundle of arrays and parameters) and
                       the clusters' rotations (vector Newton, robust fallbacks)
    simulator.py       set up once, step many times, record

Nothing is imported here, so that ``sketchex.sim.params`` costs no numba import.
"""
