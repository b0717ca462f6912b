"""Choosing a cohort's template from eigenvalues alone: the shape-DNA medoid (Reuter et
al. 2006), step 1 of :mod:`hwks_lab.correspondence.template`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import HwksError

#: Eigenvalues in the shape-DNA of :func:`shape_dna` (the first non-zero ones). 30 is in the
#: range Reuter et al. use to tell shapes apart; more reach the fine detail that differs
#: between tessellations of one shape.
DNA_EIGENVALUES = 30


@dataclass
class TemplateChoice:
    """Which subject :func:`choose_template` took, and why."""

    index: int                  # position of the template in the meshes given
    name: str
    criterion: str
    distances: np.ndarray       # (N, N) the distances the medoid was taken over
    scores: np.ndarray          # (N,) sum of each subject's distances (the medoid's is least)


# ---------------------------------------------------------------------------------------
def shape_dna(spectrum, area: float, n: int = DNA_EIGENVALUES) -> np.ndarray:
    """(n,) ``log(lambda_i * area)`` for the first ``n`` non-zero eigenvalues.

    Multiplying by the area removes the scale (eigenvalues go as 1 / length^2); the log
    weighs relative differences alike across the spectrum.
    """
    lam = np.asarray(spectrum.eigenvalues, dtype=np.float64)[spectrum.n_zero:]
    if len(lam) < n:
        raise HwksError(f"the shape-DNA needs {n} non-zero eigenvalues, the spectrum has "
                        f"{len(lam)}: compute more eigenpairs or lower n_eigenvalues")
    return np.log(np.maximum(lam[:n], 1e-300) * float(area))


def medoid(distances: np.ndarray) -> tuple[int, np.ndarray]:
    """Index of the row with the least sum of distances (the first on ties), and the sums."""
    d = np.asarray(distances, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] != d.shape[1] or len(d) == 0:
        raise HwksError(f"medoid needs a square, non-empty distance matrix, got {d.shape}")
    scores = d.sum(axis=1)
    return int(np.argmin(scores)), scores


def choose_template(meshes, spectra, n_eigenvalues: int = DNA_EIGENVALUES) -> TemplateChoice:
    """The cohort's shape-DNA medoid (criterion ``auto``).

    Parameters
    ----------
    meshes : sequence of Mesh (for the areas and names)
    spectra : sequence of Spectrum, one per mesh, each with ``n_eigenvalues`` non-zero
        eigenvalues (a study's spectra have 300)
    n_eigenvalues : int
        Length of each shape-DNA (:data:`DNA_EIGENVALUES`).

    Returns
    -------
    TemplateChoice
        The subject whose shape-DNA is nearest, in sum of Euclidean distances, to all others.
        Only eigenvalues and areas enter, so the choice does not change when a subject is
        moved rigidly or its vertices renumbered; O(N^2 n) arithmetic on N x n numbers.
    """
    meshes, spectra = list(meshes), list(spectra)
    if not meshes:
        raise HwksError("choose_template: no meshes given")
    if len(meshes) != len(spectra):
        raise HwksError(f"choose_template: {len(meshes)} meshes but {len(spectra)} spectra")
    dna = [shape_dna(s, m.area, n_eigenvalues) for m, s in zip(meshes, spectra)]
    return choose_from_dna(dna, [m.name for m in meshes])


def choose_from_dna(dna, names) -> TemplateChoice:
    """:func:`choose_template` from the subjects' :func:`shape_dna` vectors alone.

    For distributed studies: each subject's task returns its shape-DNA (a few numbers), and
    the choice needs no spectrum in memory.
    """
    dna = np.stack([np.asarray(d, dtype=np.float64) for d in dna])          # (N, n)
    if len(names) != len(dna):
        raise HwksError(f"choose_from_dna: {len(dna)} shape-DNAs but {len(names)} names")
    dist = np.linalg.norm(dna[:, None, :] - dna[None, :, :], axis=2)      # (N, N)
    index, scores = medoid(dist)
    return TemplateChoice(index, str(names[index]),
                          f"shape-DNA medoid ({dna.shape[1]} eigenvalues x area, log)",
                          dist, scores)
