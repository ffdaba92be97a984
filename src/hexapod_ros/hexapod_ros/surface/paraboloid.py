"""The ideal paraboloid z = r^2 / (4 f) and the panel frames on it (dish frame, metres).

Dish frame: origin at the vertex, z along the optical axis towards the focus. A panel frame has
x radial, y azimuthal, z along the surface normal towards the focus; it is also the base-frame
orientation of the master's hexapod, so a hexapod pose is directly a panel rigid motion.
"""
from __future__ import annotations

import numpy as np


def height(xy: np.ndarray, focal_length: float) -> np.ndarray:
    """(..., 2) aperture-plane points [m] -> (...,) paraboloid height z [m]."""
    xy = np.asarray(xy, dtype=float)
    return (xy[..., 0] ** 2 + xy[..., 1] ** 2) / (4.0 * focal_length)


def lift(xy: np.ndarray, focal_length: float) -> np.ndarray:
    """(..., 2) aperture-plane points -> (..., 3) points on the paraboloid [m]."""
    xy = np.asarray(xy, dtype=float)
    return np.concatenate([xy, height(xy, focal_length)[..., None]], axis=-1)


def normals(xy: np.ndarray, focal_length: float) -> np.ndarray:
    """(..., 2) aperture-plane points -> (..., 3) unit surface normals towards the focus."""
    xy = np.asarray(xy, dtype=float)
    n = np.concatenate([-xy / (2.0 * focal_length), np.ones(xy.shape[:-1] + (1,))], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def panel_frames(xy: np.ndarray, focal_length: float) -> np.ndarray:
    """(N, 2) panel centres in the aperture plane -> (N, 3, 3) rotations, columns (radial,
    azimuthal, normal). On the axis, where radial is undefined, radial is the dish x axis."""
    xy = np.asarray(xy, dtype=float)
    n = normals(xy, focal_length)
    r = np.hypot(xy[:, 0], xy[:, 1])
    radial = np.zeros_like(n)
    on_axis = r < 1e-9
    radial[~on_axis, :2] = xy[~on_axis] / r[~on_axis, None]
    radial[on_axis, 0] = 1.0
    # project onto the tangent plane so the frame is orthonormal on the curved surface
    radial = radial - np.sum(radial * n, axis=1, keepdims=True) * n
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    azimuthal = np.cross(n, radial)
    return np.stack([radial, azimuthal, n], axis=-1)
