"""Stages both methods use: the stroke's validation (``stroke``), the projected surface's sides
and contours (``contour``), 2D ARAP (``arap2d`` + its kernels), the example's figures and checks
(``metrics`` + its kernels)."""
