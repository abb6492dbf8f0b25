"""sketchex: sketched example shapes for example-based elastic simulation.

    mesh.py, camera.py   the tet mesh (load, check, orient, surface, primitives) and the views
    tetra.py             surface files -> tets (fTetWild, cached by content)
    deform.py            analytic example shapes (bend, twist, shear, taper, scale)
    example/             stroke -> example shape, one stage per module
    sim/                 the example-based simulation: fem (default) and shape matching
    experiment/          the experiment file, the runner, the cache, sweeps, export
    draw/                sketchex draw: the drawing page, its server and session
    tools/               benchmarks, stress tests, figures
    sparse.py            prefactored sparse solves (+ _sparse_kernels.py)
    warmup.py            compile or load every kernel before timed work
    settings.py, tolerances.py   parameter metadata; named tolerances
    cli.py               the Typer command line
"""

__version__ = "0.1.0"
