"""Stroke to example shape: the pipeline's stages, each a module, in folders that show the
two methods; each compiled kernel beside the stage it speeds up (``_<stage>_kernels.py``).

    pipeline.py    per mesh, per view, per stroke; the method chosen once (methods.method_of)
    methods.py     the Method interface and the two methods behind it
    prep.py        what is made once per mesh and per view, a stroke's job, the stage timer
    stop.py        a stroke's stop (cancelled, or over its time limit)
    options.py     the pipeline's parameters (one source; no numba)
    results.py     what a stroke produces (Example and its stats, multi-view rounds)
    shared/        stages both methods use
        stroke.py      the stroke: validation, closing, arc length
        contour.py     front/back split of the projected surface, contour loops, the paper's normals
        arap2d.py      Igarashi's two-step ARAP and flip-safe iterations   (+ _arap2d_kernels.py)
        metrics.py     silhouette fidelity (IoU, Hausdorff)                  (+ _metrics_kernels.py)
    paper/         the paper's method, literally (the baseline)
        fitting.py     the paper's normal lines
        interior.py    mass-springs for interior vertices
        method.py      PaperMethod
    improved/      the default method
        outline.py     the visible outline (union of the projected surface, T-junctions, pieces)
        fitting.py     order-preserving contour-to-stroke correspondence
        planar.py      the outline region's mesh and map onto the stroke (the picture-plane map)
        repair.py      local max-min repair of turned elements               (+ _repair_kernels.py)
        untangle.py    Garanzha et al.'s untangling                          (+ _untangle_kernels.py)
        method.py      ImprovedMethod: fit, map, carry, repair, refit
    post/          stages after either method
        volume.py      keeping the rest volume (volume = "preserve")
        multiview.py   one example from several views' strokes ([[examples]])

Nothing is imported here, so that ``sketchex.example.options`` costs no numba import.
"""
