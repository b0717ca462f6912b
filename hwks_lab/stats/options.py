"""Which statistics a study reports: the one home of the permutation and resample defaults."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from .._checks import check_int
from ..errors import HwksError

#: Mantel (and PLS, RV, partial Mantel) permutations of every study and test: with 999 the
#: smallest reachable p-value is 0.001, enough for the report's p-value to mean something
PERMUTATIONS = 999
#: bootstrap resamples of the interval of the Pearson r (subjects resampled)
RESAMPLES = 999
#: seed of the permutations and of the bootstrap
SEED = 0
#: the most permutations or bootstrap resamples a study runs: a p-value resolution of 1e-5,
#: far below any threshold a study reports against; more only makes the run longer
MAX_DRAWS = 100_000
#: frames of the skull -> face prediction: the skull's (skull and face from one scan, each
#: subject aligned by its skull, its face carried along) or the aligned face space
FRAMES = ("skull", "face")


def check_frame(frame):
    """``frame`` if it is one of :data:`FRAMES` or None (the manifest's ``frame`` column)."""
    if frame is not None and frame not in FRAMES:
        raise HwksError(f"frame must be one of {', '.join(FRAMES)} (or None: the "
                        f"manifest's frame column), got {frame!r}")
    return frame


@dataclass(frozen=True)
class StatsOptions:
    """The statistics of a study (``relationship.json``, ``covariation.json``,
    ``prediction.json``).

    Parameters
    ----------
    permutations : int
        Permutations of the Mantel and covariation tests (default :data:`PERMUTATIONS`).
    resamples : int
        Bootstrap resamples (default :data:`RESAMPLES`).
    seed : int
        Seed of the permutations and of the bootstrap (default :data:`SEED`).
    frame : {"skull", "face"} or None
        The frame of a template study's skull -> face prediction (one of :data:`FRAMES`;
        default None: the manifest's ``frame`` column says whether skull and face share one,
        :func:`hwks_lab.studies.prediction.cohort_frame`).
    """

    permutations: int = PERMUTATIONS
    resamples: int = RESAMPLES
    seed: int = SEED
    frame: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "permutations", check_int(self.permutations, "--permutations",
                                                           maximum=MAX_DRAWS,
                                                           hint="Mantel permutations"))
        object.__setattr__(self, "resamples", check_int(self.resamples, "--resamples",
                                                        maximum=MAX_DRAWS,
                                                        hint="bootstrap resamples"))
        object.__setattr__(self, "seed", check_int(self.seed, "--seed", minimum=0))
        check_frame(self.frame)

    def as_dict(self) -> dict:
        return asdict(self)
