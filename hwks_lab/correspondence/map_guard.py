"""Which of a subject's two template maps to use: its own (ZoomOut) map or the one refined
with the cohort (:mod:`.consistent`), judged by how smoothly each carries the subject's low
eigenfunctions onto the template (:func:`smoothness_leak`).

On faces the refinement fits the shape model rather than the face, and its nearest-point
maps are rougher than ZoomOut's: there the own map must stay where it is smoother. On
skulls the own maps slide, and a slid map of a smooth shape is as smooth as the right one:
there the same rule keeps wrong maps. The cohort tells the two apart (:func:`cohort_guard`):
where the refined maps are, at the cohort's median, about as smooth as the own ones, a
refined map is used unless it is clearly rougher than the own one; where they are clearly
rougher, each subject keeps the smoother of its two maps.
"""

from __future__ import annotations

import numpy as np

#: Eigenfunctions pulled back, and the template eigenfunctions they are projected on, of
#: :func:`smoothness_leak`.
LEAK_K = (30, 100)
#: The cohort's median leak ratio (refined / own) up to which the cohort's refined maps count
#: as smooth (:func:`cohort_guard`). Measured with the maps alone
#: (``benchmarks/bench_template_maps.py``, 2 ZoomOut steps on the refined maps): sample
#: skulls of seeds 0, 1, 2 0.83, 0.93, 0.97; sample faces 1.18, 1.29, 1.28; the 20 ICT faces
#: 1.56. 1.1 lies between the two groups.
COHORT_LEAK_RATIO = 1.1
#: In such a cohort, a refined map is used up to this many times its own map's leak.
LEAK_TOLERANCE = 1.2


def smoothness_leak(p2p_ts, spectrum, template_spectrum, k1: int = LEAK_K[0],
                    k2: int = LEAK_K[1]) -> float:
    """How roughly a map carries smooth functions: the subject's eigenfunctions 1 to ``k1``
    pulled back onto the template through ``p2p_ts``, and the mean share of their energy
    (M-norm on the template) outside the template's first ``k2`` eigenfunctions.

    0 for an isometry between shapes with the same spectrum. A map that jumps between
    neighbouring vertices makes the pulled-back functions rough and raises it. A map that
    is smooth but slid does not. Measured on the renumbered sample jaw cohort (24 subjects,
    k 30 in 100): true maps 0.0001-0.0029, ZoomOut maps 0.0002-0.0086, nearest-point maps
    of the refinement after 2 ZoomOut steps 0.0003-0.0098.
    """
    k2 = min(int(k2), template_spectrum.k)
    k1 = min(int(k1), spectrum.k, k2)
    F = spectrum.eigenvectors[np.asarray(p2p_ts), 1:k1]
    MF = template_spectrum.mass[:, None] * F
    C = template_spectrum.eigenvectors[:, :k2].T @ MF
    total = np.maximum((F * MF).sum(axis=0), 1e-300)
    return float(np.mean(1.0 - (C * C).sum(axis=0) / total))


def pair_leak(p2p_ab, p2p_ba, spectrum_a, spectrum_b) -> float:
    """:func:`smoothness_leak` of a two-way pair map, the mean of both directions (B's
    eigenfunctions pulled back onto A through ``p2p_ab``, and A's onto B)."""
    return 0.5 * (smoothness_leak(p2p_ab, spectrum_b, spectrum_a)
                  + smoothness_leak(p2p_ba, spectrum_a, spectrum_b))


def leaks(refined, own, spectrum, template_spectrum):
    """``(leak_refined, leak_own)``: :func:`smoothness_leak` of a subject's refined and own
    template maps."""
    return tuple(smoothness_leak(m.p2p_ts, spectrum, template_spectrum) for m in (refined, own))


def cohort_guard(leak_refined, leak_own, ratio: float = COHORT_LEAK_RATIO,
                 tolerance: float = LEAK_TOLERANCE):
    """``(use_refined, median_ratio, tolerance)``: which refined maps of a cohort to use.

    ``leak_refined``, ``leak_own``: each refined subject's two leaks (:func:`leaks`). Where
    the median of ``leak_refined / leak_own`` is at most ``ratio``, a refined map is used
    where its leak is at most ``tolerance`` times the own map's; otherwise only where it is
    not above it (the tolerance returned is the one applied).

    Why: measured with the maps alone (mean error in mm against the truth over the 23
    subjects but the template; the refinement with its second search), the sample skulls of
    seeds 0, 1, 2 with the own maps 3.47, 4.43, 3.53; every refined map 0.71, 3.71, 1.55; a
    refined map only where its leak is not above the own map's 1.08, 3.45, 2.41; up to
    1.2 times it 0.71, 3.46, 1.52 (1.15 the same, 1.3 0.71, 3.54, 1.52). The leaks of right
    maps vary 30-fold, so a ratio a little over 1 does not tell a worse map. On the sample
    and the ICT faces the refined maps are rougher than the own ones at the cohort's median,
    and a refined map is used only where it is smoother: sample faces 1.09, 1.30, 1.25 mm
    against 1.15, 1.53, 1.26 with their own maps and 1.21, 1.99, 1.62 with every refined
    map; ICT faces 0.35 (own 0.35, every refined 0.46). The two constants were chosen on
    these cohorts.
    """
    lr, lo = np.asarray(leak_refined, dtype=np.float64), np.asarray(leak_own, dtype=np.float64)
    if lr.shape != lo.shape:
        raise ValueError(f"cohort_guard: {lr.size} refined and {lo.size} own leaks")
    if lr.size == 0:
        return np.zeros(0, bool), float("nan"), 1.0
    median = float(np.median(lr / np.maximum(lo, 1e-300)))
    tol = float(tolerance) if median <= ratio else 1.0
    return lr <= tol * lo, median, tol
