"""Regions over the directions of the sample cohorts (planted coupling) and sphere point sets
of any size (the ``--skull-vertices`` topology), for :mod:`hwks_lab.cohorts.samples`."""

from __future__ import annotations

import numpy as np

from .._checks import check_choice
from ..geometry import orient_outward

#: planted-coupling regions: name -> elliptical caps (centre direction, angular semi-axes
#: (side-ish, up-ish) in radians); a region with several caps is their union. Axes: x side,
#: y up, z front (the samples' frame).
REGIONS = {
    "nose": (((0.0, -0.22, 0.975), (0.20, 0.26)),),
    "mouth": (((0.0, -0.50, 0.87), (0.30, 0.14)),),
    "jaw": (((0.0, -0.80, 0.60), (0.55, 0.30)),),
    "orbits": (((0.36, 0.0, 0.93), (0.25, 0.20)), ((-0.36, 0.0, 0.93), (0.25, 0.20))),
    "forehead": (((0.0, 0.36, 0.93), (0.60, 0.20)),),
}
#: width of the mask's fade across a region's edge (radians, about 5 degrees)
FADE = np.deg2rad(5.0)


def unit(v) -> np.ndarray:
    """``v`` scaled to unit length along its last axis."""
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def cap_radius(d, centre, semi_axes):
    """Normalised squared elliptical radius of the directions ``d`` (n, 3) around ``centre``.

    Gnomonic-like local coordinates ``(u, w) / h`` about the centre, divided by the tangents
    of the angular semi-axes: ``<= 1`` inside the cap. Also returns ``d @ centre > 0`` (the
    front hemisphere of the centre, where the coordinates mean something).
    """
    c = unit(centre)
    up = np.array([0.0, 1.0, 0.0])
    e1 = unit(np.cross(up, c)) if abs(c @ up) < 0.99 else np.array([1.0, 0.0, 0.0])
    e2 = np.cross(c, e1)
    ax, ay = semi_axes
    u, w, h = d @ e1, d @ e2, np.maximum(d @ c, 1e-9)
    return (u / h / np.tan(ax)) ** 2 + (w / h / np.tan(ay)) ** 2, d @ c > 0


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def check_region(region) -> str:
    """``region`` (case and spaces ignored) when it names one of :data:`REGIONS`."""
    name = region.strip().lower() if isinstance(region, str) else region
    return check_choice(name, "--coupling", sorted(REGIONS))


def region_mask(d, region: str) -> np.ndarray:
    """Smooth mask in [0, 1] of the region over the unit directions ``d`` (n, 3).

    1 inside the region's caps, 0 outside, with a smoothstep fade of :data:`FADE` radians
    centred on the edge (the angular distance to the edge is approximated by the elliptical
    radius times the mean semi-axis).
    """
    d = np.asarray(d, dtype=np.float64)
    m = np.zeros(len(d))
    for centre, semi in REGIONS[check_region(region)]:
        q, front = cap_radius(d, centre, semi)
        past_edge = (np.sqrt(q) - 1.0) * float(np.mean(semi))
        m = np.maximum(m, np.where(front, _smoothstep(0.5 - past_edge / FADE), 0.0))
    return m


def fibonacci_sphere(n: int):
    """(unit directions (n, 3), triangles) of ``n`` near-uniform points on the sphere.

    The Fibonacci (golden-angle) spiral, triangulated by its convex hull (every point is a
    hull vertex), triangles oriented outwards.
    """
    from scipy.spatial import ConvexHull

    i = np.arange(n) + 0.5
    y = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - y * y)
    a = np.pi * (3.0 - np.sqrt(5.0)) * i
    d = np.stack([r * np.cos(a), y, r * np.sin(a)], axis=1)
    f = ConvexHull(d).simplices.astype(np.int64)
    return d, orient_outward(d, f, np.zeros(3), each_face=True)
