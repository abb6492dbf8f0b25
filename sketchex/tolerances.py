"""Named tolerances, in one place."""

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

# Stroke vertices turning by more than this are sharp corners the contour must reach.
CORNER_ANGLE_DEG = 35.0

# Camera: perspective points must be in front of the eye by more than this (world units
# relative to the eye-target distance).
NEAR_REL = 1e-6
# A stroke corner is drawn to a contour corner turning the same way within this arc-length
# fraction of where the alignment puts it.
CORNER_ATTRACTION = 0.08
