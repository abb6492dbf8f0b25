"""Experiments: the TOML schema (built from the stages' parameter dataclasses), the runner
that computes and writes a run folder atomically, the example cache and parameter sweeps.

    schema.py   Pydantic models of the experiment file (importable without numba)
    runner.py   compute an experiment, check it, write outputs and the recording
    cache.py    examples cached by content hash
    sweep.py    a base experiment over a grid of dotted keys
    edit.py     strokes saved into (and deleted from) an experiment file, keeping its formatting
    svg_stroke.py   strokes read from SVG files
    export.py   a run folder in other programs' formats (pvd, glTF, vtu, msh, node)
"""
