"""Look-at cameras with perspective or orthographic projection, in window (pixel) coordinates.

Conventions (METHOD.md section 3): the camera looks down its -z axis (OpenGL); window
coordinates have their origin top-left, x right, y down; a point at NDC (x, y) lands at
((x + 1) / 2 * width, (1 - y) / 2 * height). The stored depth is the view-space distance
``d = -z_view`` along the viewing axis, so a moved vertex that keeps ``d`` keeps its depth.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .tolerances import NEAR_REL


class CameraError(ValueError):
    """An impossible camera or a mesh the camera cannot see."""


@dataclass(frozen=True)
class Camera:
    """A look-at camera.

    Attributes
    ----------
    eye, target, up : (3,) float
    projection : "perspective" or "orthographic"
    fov_y_deg : vertical field of view (perspective)
    ortho_height : world units spanned by the image height (orthographic)
    width, height : viewport in pixels
    """

    eye: tuple
    target: tuple
    up: tuple = (0.0, 1.0, 0.0)
    projection: str = "perspective"
    fov_y_deg: float = 40.0
    ortho_height: float = 3.0
    width: int = 600
    height: int = 600

    def __post_init__(self):
        eye, target, up = (np.asarray(x, float) for x in (self.eye, self.target, self.up))
        for name, x in (("eye", eye), ("target", target), ("up", up)):
            if x.shape != (3,) or not np.isfinite(x).all():
                raise CameraError(f"camera {name} must be 3 finite numbers, got {getattr(self, name)}")
        if self.projection not in ("perspective", "orthographic"):
            raise CameraError(f"camera projection must be 'perspective' or 'orthographic', got {self.projection!r}")
        if np.linalg.norm(target - eye) <= 1e-12 * max(1.0, np.linalg.norm(eye)):
            raise CameraError("camera eye and target coincide")
        f = (target - eye) / np.linalg.norm(target - eye)
        if np.linalg.norm(up) == 0 or np.linalg.norm(np.cross(f, up / np.linalg.norm(up))) < 1e-9:
            raise CameraError(f"camera up {list(self.up)} is parallel to the viewing direction")
        if not (int(self.width) == self.width and int(self.height) == self.height and self.width > 0 and self.height > 0):
            raise CameraError(f"camera viewport must be positive integers, got {self.width} x {self.height}")
        if self.projection == "perspective" and not (0.0 < self.fov_y_deg < 180.0):
            raise CameraError(f"camera fov_y_deg must be in (0, 180), got {self.fov_y_deg}")
        if self.projection == "orthographic" and not (np.isfinite(self.ortho_height) and self.ortho_height > 0):
            raise CameraError(f"camera ortho_height must be > 0, got {self.ortho_height}")

    # --------------------------------------------------------------- frames
    @cached_property
    def rotation(self) -> np.ndarray:
        """World-to-view rotation ``(3, 3)``; rows are the camera's x, y, z axes in world."""
        eye, target, up = (np.asarray(x, float) for x in (self.eye, self.target, self.up))
        f = target - eye
        f /= np.linalg.norm(f)
        s = np.cross(f, up)
        s /= np.linalg.norm(s)
        u = np.cross(s, f)
        return np.stack([s, u, -f])

    @property
    def aspect(self) -> float:
        return self.width / self.height

    @property
    def _half_extent(self) -> float:
        """Half the image height, in view units at depth 1 (perspective) or absolute (ortho)."""
        if self.projection == "perspective":
            return float(np.tan(np.radians(self.fov_y_deg) / 2))
        return self.ortho_height / 2

    def to_view(self, X: np.ndarray) -> np.ndarray:
        """World points ``(n, 3)`` in view coordinates ``(n, 3)``."""
        return (np.asarray(X, float) - np.asarray(self.eye, float)) @ self.rotation.T

    def from_view(self, Xv: np.ndarray) -> np.ndarray:
        return np.asarray(Xv, float) @ self.rotation + np.asarray(self.eye, float)

    # --------------------------------------------------------------- projection
    def project(self, X: np.ndarray, check: bool | np.ndarray = True) -> tuple[np.ndarray, np.ndarray]:
        """Project world points to window coordinates.

        ``check``: raise :class:`CameraError` if a point is at or behind a perspective camera's
        eye (an ``(n,) bool`` mask: only those points are checked).

        Returns
        -------
        P : (n, 2) float, pixels (origin top-left, y down)
        depth : (n,) float, view-space distance in front of the eye
        """
        Xv = self.to_view(X)
        depth = -Xv[:, 2]
        if self.projection == "perspective":
            near = NEAR_REL * np.linalg.norm(np.subtract(self.target, self.eye))
            behind = (depth <= near) & (np.asarray(check, bool) if not isinstance(check, bool) else check)
            if np.any(behind):
                raise CameraError(f"{int(np.sum(behind))} mesh vertices are at or behind the perspective camera's eye")
            scale = 1.0 / (np.maximum(depth, near) * self._half_extent)
        else:
            scale = np.full(len(Xv), 1.0 / self._half_extent)
        ndc_x = Xv[:, 0] * scale / self.aspect
        ndc_y = Xv[:, 1] * scale
        P = np.column_stack([(ndc_x + 1) * 0.5 * self.width, (1 - ndc_y) * 0.5 * self.height])
        return P, depth

    def unproject(self, P: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Window coordinates ``(n, 2)`` at view-space ``depth (n,)`` back to world ``(n, 3)``."""
        P = np.asarray(P, float)
        depth = np.asarray(depth, float)
        ndc_x = 2 * P[:, 0] / self.width - 1
        ndc_y = 1 - 2 * P[:, 1] / self.height
        h = self._half_extent * (depth if self.projection == "perspective" else 1.0)
        Xv = np.column_stack([ndc_x * h * self.aspect, ndc_y * h, -depth])
        return self.from_view(Xv)

    def pixels_per_unit(self, depth: float) -> float:
        """How many pixels one world unit spans at view depth ``depth``."""
        h = self._half_extent * (depth if self.projection == "perspective" else 1.0)
        return self.height / (2 * h)
