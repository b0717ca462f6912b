"""Shapes that stand in for a subject in tests: not of the cohort's kind, same topology."""

from __future__ import annotations

import numpy as np


def flattened_ball(vertices: np.ndarray) -> np.ndarray:
    """(n, 3) each vertex sent to a ball of the shape's mean radius about its centroid,
    flattened to 0.3 in y: a subject no skull model can fit, with the skull's faces."""
    v = np.asarray(vertices, dtype=np.float64)
    centre = v.mean(axis=0)
    d = v - centre
    r = np.linalg.norm(d, axis=1).mean()
    return centre + r * d / np.linalg.norm(d, axis=1, keepdims=True) * [1.0, 0.3, 1.0]
