"""The example-based simulation (Koyama et al. 2012's examples), two solvers.

    params.py          the simulation's parameters (one source; no numba), both solvers'
    colliders.py       the collider table: planes, spheres, boxes, a signed distance each
    scene.py           gravity, colliders, pins, handles
    fem.py             the default solver: implicit finite elements, projected L-BFGS (numpy reference)
    _fem_kernels.py    its compiled step (and the colliders' compiled signed distances)
    fem_simulator.py   set it up once, step many times, record; make_simulator picks the solver
    rotations.py       polar rotations of 3x3 maps (numpy reference)
    shape_matching.py  clusters, examples, weights, goals and the numpy reference step
    _step_kernels.py   the fused compiled step (one bundle of arrays and parameters) and
                       the clusters' rotations (vector Newton, robust fallbacks)
    simulator.py       set up once, step many times, record (shape matching; the run loop both share)
    build.py           which build of a compiled step runs: threaded, serial, or the faster as it goes

Nothing is imported here, so that ``sketchex.sim.params`` costs no numba import.
"""
