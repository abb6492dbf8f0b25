"""Turns finished sketchex results into a Rerun recording. Algorithms never call Rerun;
this package only reads their result objects.

    recording.py   a run's recording: entities and the blueprint (tabs)
    bench.py       the benchmark's recording
    viewer.py      the Rerun viewer: native, web, headless screenshots

Entity hierarchy (pixel coordinates in ``views/``, world coordinates in ``world/``)::

    views/<view>/rest/front, rest/back        projected surface triangles of each side (edges)
    views/<view>/contour/points, normals      contour points and the paper's normals (arrows)
    views/<view>/outline                      the visible outline (improved method)
    views/<view>/strokes/<stroke>/stroke      the stroke, closed
    views/<view>/strokes/<stroke>/line_hits   where the normal lines cross the stroke (paper)
    views/<view>/strokes/<stroke>/fallbacks   points whose line missed (nearest stroke point)
    views/<view>/strokes/<stroke>/fitted      the fitted contour (in outline or loop order)
    views/<view>/strokes/<stroke>/planar      the outline region's mesh, mapped onto the stroke (improved)
    views/<view>/strokes/<stroke>/relaxed     the relaxed 2D mesh (both sides)
    views/<view>/examples/<example>/stroke    a multi-view example: this view's stroke
    views/<view>/examples/<example>/surface   ... and the example's surface seen in this view
    examples/<example>/residuals              ... its IoU and Hausdorff per view (a table)
    world/rest                                rest surface
    world/cameras/<view>                      each view's camera (pinhole frustum)
    world/examples/<stroke>/backprojected     surface un-projected at its own depth
    world/examples/<stroke>/relaxed           the 3D example (interior relaxed)
    world/examples/<example>/combined         a multi-view example
    world/sim/mesh                            simulated surface on timelines frame and sim_time
    world/sim/colliders/<k>_<shape>           every collider: planes (the floor among them), spheres, boxes
    metrics/weights/<example>                 example weights over the simulation
    metrics/energy/{kinetic,potential,elastic}
    metrics/volume/body                       the body's volume over its rest volume
    summary                                   a markdown table of the accuracy figures

Timings are left out on purpose: two runs of one experiment give equal recordings.
"""

from __future__ import annotations

from .recording import record_run

__all__ = ["record_run"]
