"""Named tolerances, in one place.

The compiled kernels bake the ones they read into their builds; ``warmup.warm_up`` notices a
change here (the modules a kernel imports from are stamped beside its cache) and compiles
those kernels again."""

# A tet whose |volume| is below this times (bounding-box diagonal)^3 is degenerate.
DEGENERATE_TET_REL_VOLUME = 1e-14

# A deformed tet with |volume| below this times its rest volume is flat (round-off), not inverted.
FLAT_TET_REL = 1e-9

# A 2D triangle whose rest |area| is below this times (2D bbox diagonal)^2 is edge-on:
# its orientation is undefined, so it is neither counted as folded nor used as a fold guard.
EDGE_ON_REL_AREA = 1e-9

# Contour normals: where the angle between the two contour edges deviates from straight by
# less than this, the edge perpendicular is used instead of the bisector (paper section 2.2).
STRAIGHT_CONTOUR_DEG = 5.0

# Strokes: points closer than this (pixels) to the previous one are duplicates.
STROKE_DUPLICATE_PX = 1e-6
# A stroke whose |area| is below this fraction of its bounding box area is degenerate.
STROKE_MIN_REL_AREA = 1e-3
# A stroke that crosses itself: loops it encloses beside its largest region are a shaky hand's
# (and left out) up to this fraction of that region's area; larger ones make it several regions (refused).
STROKE_LOOP_REL = 0.05
# A stroke must span at least this many pixels each way (smaller is a slip of the pen).
STROKE_MIN_PX = 5.0
# ... and stay within this many pixels of the origin (further is a typo, not a drawing).
STROKE_MAX_PX = 1e6

# Stroke vertices turning by more than this are sharp corners the contour must reach.
CORNER_ANGLE_DEG = 35.0

# Camera: perspective points must be in front of the eye by more than this (world units
# relative to the eye-target distance).
NEAR_REL = 1e-6
# A stroke corner is drawn to a contour corner turning the same way within this arc-length
# fraction of where the alignment puts it.
CORNER_ATTRACTION = 0.08

# Improved method: the repair may move outline vertices by at most this fraction of the
# stroke's bounding-box diagonal, and no surface vertex beyond the stroke by more (the
# silhouette stays within it).
OUTLINE_REACH_REL = 0.0025

# Improved method: another fit round (the example's own outline re-traced) runs while the
# re-projected silhouette is farther from the stroke than this.
REFIT_IOU = 0.98
REFIT_HAUSDORFF_REL = 0.025

# Improved method's nudge rounds: the silhouette's shortfall at an outline node is looked for
# this fraction of the stroke's diagonal inward, and the node pushed out by NUDGE_STEP of it
# (the map's stretch carries the vertices near it about as far again: a full step puts some
# outside the stroke).
NUDGE_REACH_REL = 0.05
NUDGE_STEP = 0.5

# Improved method's refit rounds: outline nodes move toward their nearest stroke point, the
# more the nearer, fully on the stroke and not at all this fraction of the stroke's diagonal
# away (a refit closes the notches the last round left without reshuffling the rest).
SNAP_REL = 0.1

# Repair (sketchex.example.improved.repair): elements below REPAIR_MARGIN relative measure are repaired and
# lifted to REPAIR_TARGET where they can be; a vertex moves at most REPAIR_RADIUS mean
# incident edge lengths per move (four times that in all); a vertex that cannot mend its
# elements alone waits REPAIR_PATIENCE sweeps before taking its best move anyway; sweeping
# stops after REPAIR_STALL_SWEEPS sweeps without fewer bad elements, joint moves of an element's
# vertices run for REPAIR_CLUSTER_ROUNDS rounds.
REPAIR_MARGIN = 1e-4
REPAIR_TARGET = 0.05
REPAIR_RADIUS = 0.5
REPAIR_SWEEPS = 60
REPAIR_PATIENCE = 3
REPAIR_STALL_SWEEPS = 6
REPAIR_CLUSTER_ROUNDS = 6
# A screen vertex's move gets a row for each stroke segment within twice its radius (the
# nearest REPAIR_STROKE_ROWS), closing at most REPAIR_STROKE_GAP_KEPT of its gap to each.
REPAIR_STROKE_ROWS = 32
REPAIR_STROKE_GAP_KEPT = 0.99

# Simulation: a shape-matching cluster whose moment matrix has a condition number above this
# (members nearly in a plane or on a line) grows by a ring (sketchex.sim.shape_matching).
CLUSTER_MAX_CONDITION = 15.0
