"""Stroke to example shape: the stages of the pipeline, each a module, each compiled kernel
beside the stage it speeds up (``_<stage>_kernels.py``).

    stroke.py      the stroke: validation, closing, arc length
    contour.py     front/back split of the projected surface, contour loops, the paper's normals
    outline.py     the visible outline (union of the projected surface, T-junctions, pieces)
    fitting.py     contour-to-stroke correspondence (the paper's normal lines; order-preserving)
    planar.py      the outline region's mesh and map onto the stroke (the picture-plane map)
    arap2d.py      Igarashi's two-step ARAP and flip-safe iterations   (+ _arap2d_kernels.py)
    interior.py    the paper's mass-springs for interior vertices
    untangle.py    Garanzha et al.'s untangling                          (+ _untangle_kernels.py)
    repair.py      local max-min repair of turned elements               (+ _repair_kernels.py)
    metrics.py     silhouette fidelity (IoU, Hausdorff)                  (+ _metrics_kernels.py)
    volume.py      keeping the rest volume (volume = "preserve")
    multiview.py   one example from several views' strokes ([[examples]])
    options.py     the pipeline's parameters (one source; no numba)
    results.py     what a stroke produces (Example and its stats)
    pipeline.py    per mesh, per view, per stroke; the method chosen once:
    improved_method.py   fit the outline, map its region, carry, repair, refit (default)
    paper_method.py      the paper's stages, literally (the baseline)

Nothing is imported here, so that ``sketchex.example.options`` costs no numba import.
"""
