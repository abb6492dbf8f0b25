"""Measuring tools.

    bench.py      run time against error: examples, methods, real meshes, caching
    bench_sim.py  the simulation's rows: steps per second, per part, accuracy against dt
    rows.py       the typed row both measure into
    report.py     rows -> the README's tables, CSV/JSON and plots (measures nothing)
    stress.py     random and adversarial inputs, stability of the simulation
"""
