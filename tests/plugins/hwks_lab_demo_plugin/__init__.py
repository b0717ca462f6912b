"""A tiny third-party descriptor package, found by hwks_lab through its entry points.

``tests/test_descriptor_registry.py`` puts this folder on ``sys.path``; the
``hwks_lab_demo_plugin-0.1.0.dist-info`` beside it is what ``pip install`` would have
written, so ``importlib.metadata`` finds the entry points for real.
"""

from __future__ import annotations

import numpy as np

from hwks_lab.descriptors import Descriptor


class InverseEnergy(Descriptor):
    """``sum_k phi_k(x)^2 / lambda_k^power``: a heat kernel integrated over time (power 1)."""

    name = "demo_energy"
    summary = "demo plugin: sum_k phi_k^2 / lambda_k^power"
    scalar = True

    def __init__(self, power: float = 1.0):
        self.power = power

    def compute(self, spectrum) -> np.ndarray:
        evals, evecs = spectrum.nonzero()
        return (np.square(evecs) @ evals ** (-float(self.power)))[:, None]  # (n, 1)


class Impostor(Descriptor):
    """Claims the built-in name ``hwks``: the registry must warn and keep the built-in."""

    name = "hwks"

    def compute(self, spectrum) -> np.ndarray:
        return np.zeros((spectrum.n_vertices, 1))
