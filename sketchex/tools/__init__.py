"""Measuring tools.

    bench.py           run time against error: examples, methods, real meshes, caching (sketchex bench)
    bench_sim.py       the simulation's rows: steps per second, per part, accuracy against dt
    bench_material.py  the material section: one material at every resolution, real meshes, fem's speed
    bench_future.py    volume and several views
    bench_draw.py      the drawing page's feedback time in Chromium (browser.py: Playwright on Debian's Chromium)
    rows.py            the typed row they measure into
    report.py          rows -> tables, CSV/JSON and plots (measures nothing)
    figures.py         the documentation's pictures
    stress.py          random and adversarial inputs, stability of the simulation (sketchex stress)
"""
