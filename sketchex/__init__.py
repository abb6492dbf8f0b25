"""sketchex: sketched example shapes for example-based elastic simulation.

    mesh/                the tet mesh: type and checks, files, primitives, surface files -> tets (fTetWild)
    camera.py            the views and their pixel conventions
    polygon.py           the 2D polygon toolkit (strokes, contours, outlines)
    deform.py            analytic example shapes (bend, twist, shear, taper, scale)
    example/             stroke -> example shape: shared/, paper/, improved/, post/ stages; pipeline.py
    sim/                 the example-based simulation: fem (default) and shape matching
    experiment/          the experiment file (schema: data), loading its mesh, the runner, the cache, sweeps, export
    draw/                sketchex draw: the drawing page, its server and session
    tools/               benchmarks, stress tests, figures
    sparse.py            prefactored sparse solves (+ _sparse_kernels.py)
    warmup.py            compile or load every kernel before timed work
    settings.py, tolerances.py   parameter metadata; named tolerances
    cli.py               the Typer command line
"""

__version__ = "0.1.0"
