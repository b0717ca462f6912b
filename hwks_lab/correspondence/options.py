"""How a cohort's meshes are mapped to each other: the one home of the map options and defaults.

A study maps its pairs one of three ways, each a map planner of
:mod:`hwks_lab.studies.planners`: one map per pair by a correspondence plugin (``pairwise``),
one map per subject to a template with the pair maps composed through it (``template``), or
the fields compared on the template without pair maps (``template-space``). Which one a
:class:`MapOptions` asks for is :attr:`MapOptions.planner`.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import HwksError
from . import get as get_correspondence
from .template import DEFAULT_REFINE, check_refine

#: the correspondence plugin of a study's pair maps, and of a template study's subject maps
CORRESPONDENCE = "zoomout"
#: the ``correspondence`` of a study that maps through a template: no plugin has this name,
#: it chooses the template map planner (one map per subject, pair maps composed through it)
TEMPLATE = "template"
#: ``distance`` choices; the first is the default (the paper's measure over each pair's maps)
DISTANCES = ("maps", "template")


@dataclass(frozen=True)
class MapOptions:
    """How a study maps its pairs.

    Parameters
    ----------
    correspondence : str or Correspondence
        A registered correspondence (default :data:`CORRESPONDENCE`), a plugin instance, or
        :data:`TEMPLATE`: one map per subject to a template per modality, pair maps composed
        through it (:mod:`hwks_lab.studies.template_maps`).
    template : "auto", "mean", a mesh path, or per modality, optional
        Template studies only (``{"skull": ..., "face": ...}`` or ``"skull=PATH,face=auto"``;
        default ``"auto"``, checked against the manifest's modalities by the planner).
    refine : int, optional
        Template studies only: ZoomOut steps on each composed pair map (default
        :data:`hwks_lab.correspondence.template.DEFAULT_REFINE`).
    distance : {"maps", "template"}
        ``"maps"`` (default): the paper's symmetric cosine distance over each pair's two-way
        map; ``"template"`` (template studies only): the fields pulled back onto the
        template, compared by one matrix product (:mod:`hwks_lab.studies.template_space`).
    """

    correspondence: object = CORRESPONDENCE
    template: object = None
    refine: int | None = None
    distance: str = DISTANCES[0]

    def __post_init__(self):
        if self.distance not in DISTANCES:
            raise HwksError(f"distance must be one of {', '.join(DISTANCES)}, "
                            f"got {self.distance!r}")
        if not self.through_template:
            if self.distance != DISTANCES[0]:
                raise HwksError("distance 'template' compares fields on a template: give "
                                f"correspondence='{TEMPLATE}' (got {self.correspondence!r})")
            if self.template is not None or self.refine is not None:
                raise HwksError("template and refine choose how a template study maps its "
                                f"pairs: give correspondence='{TEMPLATE}' (got "
                                f"{self.correspondence!r})")
            return
        if self.distance == DISTANCES[1] and self.refine is not None:
            raise HwksError(f"refine {self.refine!r} refines the maps of pairs; distance "
                            "'template' maps no pair (each subject is compared on the "
                            "template): leave refine out")
        object.__setattr__(self, "refine", None if self.refine is None
                           else check_refine(self.refine, "--refine"))

    @property
    def through_template(self) -> bool:
        """True when the pairs are mapped through a template (one map per subject)."""
        return isinstance(self.correspondence, str) and self.correspondence == TEMPLATE

    @property
    def planner(self) -> str:
        """The name of the map planner these options ask for (:mod:`hwks_lab.studies.planners`)."""
        if not self.through_template:
            return "pairwise"
        return "template-space" if self.distance == DISTANCES[1] else "template"

    @property
    def refine_steps(self):
        """``refine``, or its default when not given."""
        return DEFAULT_REFINE if self.refine is None else self.refine

    def plugin(self):
        """The correspondence plugin of the pair maps (pairwise studies)."""
        return get_correspondence(self.correspondence)

    def as_dict(self) -> dict:
        c = self.correspondence
        return {"correspondence": c if isinstance(c, str) else repr(c),
                "template": self.template, "refine": self.refine, "distance": self.distance}
