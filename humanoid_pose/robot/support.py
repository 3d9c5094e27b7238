"""Support geometry: convex hulls on the floor and a point's margin inside them [m].

The support polygon of a stance is the convex hull of the contact points on the
floor (:meth:`humanoid_pose.robot.humanoid.Humanoid.support_polygon`); balance asks how far
the centre of mass's ground projection is inside it. Motion planning, the balance
controller, IK and the physics verdict all read it from here.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

__all__ = [
    "signed_margin",
    "convex_hull_xy",
]


def signed_margin(point: npt.ArrayLike, polygon: np.ndarray) -> float:
    """Signed distance of a 2D point to a convex polygon's edge, positive inside [m].

    Args:
        point: (2,).
        polygon: (K, 2) vertices in counter-clockwise order (a hull from
            :meth:`~humanoid_pose.robot.humanoid.Humanoid.support_polygon`). With fewer than
            3 vertices, minus the distance to the segment or point.
    """
    p = np.asarray(point, dtype=float)[:2]
    poly = np.asarray(polygon, dtype=float)
    if len(poly) == 0:
        return -np.inf
    if len(poly) < 3:
        a, b = poly[0], poly[-1]
        e = b - a
        t = 0.0 if not e.any() else float(np.clip((p - a) @ e / (e @ e), 0, 1))
        return -float(np.linalg.norm(p - (a + t * e)))
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([edges[:, 1], -edges[:, 0]], 1) / np.linalg.norm(edges, axis=1)[:, None]
    dist = -np.sum((p - poly) * normals, axis=1)  # Positive on the inner side of each edge.
    if (dist >= 0).all():
        return float(dist.min())
    # Outside: exact distance to the nearest edge segment.
    best = np.inf
    for a, e in zip(poly, edges):
        t = float(np.clip((p - a) @ e / (e @ e), 0, 1))
        best = min(best, float(np.linalg.norm(p - (a + t * e))))
    return -best


def convex_hull_xy(points: np.ndarray) -> np.ndarray:
    """Convex hull of (N, 2) points, (K, 2) counter-clockwise; a line's two extreme
    points or the points themselves when fewer than three are distinct."""
    uniq = np.unique(np.round(points, 9), axis=0)
    if len(uniq) < 3:
        return uniq
    try:
        hull = ConvexHull(uniq)
    except QhullError:  # Collinear points: keep the two extremes.
        d = uniq - uniq.mean(0)
        axis = np.linalg.svd(d)[2][0]
        t = d @ axis
        return uniq[[np.argmin(t), np.argmax(t)]]
    return uniq[hull.vertices]
