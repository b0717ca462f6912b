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
from .template import DEFAULT_REFINE, PAIR_MAPS, check_pair_maps, check_refine

#: the correspondence plugin of a study's pair maps, and of a template study's subject maps
CORRESPONDENCE = "zoomout"
#: the ``correspondence`` of a study that maps through a template: no plugin has this name,
#: it chooses the template map planner (one map per subject, pair maps composed through it)
TEMPLATE = "template"
#: ``distance`` choices; the first is the default (the paper's measure over each pair's maps)
DISTANCES = ("maps", "template")
#: ``cohort`` choices of a template study; the first is the default. ``repair``: every
#: subject's map checked against the cohort's mean, a wrong one redone and kept only when it
#: falls into the cohort's range; ``consistent``: first the groupwise refinement of every map
#: (:func:`hwks_lab.correspondence.consistent.refine_maps`: better skull maps, no better
#: face maps, so not the default), then the repair; ``none``: the subject maps as they are.
COHORT_MAPS = ("repair", "consistent", "none")


def parse_per_modality(text: str, option: str, noun: str, example: str) -> dict:
    """``{modality: value}`` of a per-modality option written ``"skull=A,face=B"``; an error
    naming ``option`` for a part that is not ``MODALITY=VALUE`` or a modality given twice.
    The one parser of ``template`` and ``cohort``."""
    pairs = [[x.strip() for x in part.split("=", 1)] for part in text.split(",")]
    keys = [p[0] for p in pairs]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise HwksError(f"{option} {text!r}: {', '.join(twice)} given twice (which one is "
                        "meant?)")
    if any(len(p) != 2 or not all(p) for p in pairs):
        raise HwksError(f"{option} {text!r}: each part must be MODALITY={noun} (e.g. "
                        f"{example})")
    return dict(pairs)


def _check_modes(value, option: str, choices, example: str, text_option: str):
    """A per-modality option (``cohort``, ``pair_maps``) as None, a mode, or
    ``{modality: mode}``; an error naming ``option`` and a bad mode (``text_option``: a
    badly written ``"skull=A,face=B"``)."""
    if value is None:
        return None
    if isinstance(value, str) and "=" in value:
        value = parse_per_modality(value, text_option, "MODE", example)
    values = value.values() if isinstance(value, dict) else [value]
    for v in values:
        if not isinstance(v, str) or v not in choices:
            raise HwksError(f"{option} must be one of {', '.join(choices)}, got {v!r}")
    return dict(value) if isinstance(value, dict) else value


def _modes_of(value, default: str, modalities, option: str) -> dict:
    """``{modality: mode}`` of a checked per-modality option (``default`` where it names
    none); an error for a modality the manifest does not have."""
    if isinstance(value, dict):
        unknown = sorted(set(value) - set(modalities))
        if unknown:
            raise HwksError(f"{option}: {', '.join(unknown)} not among the manifest's "
                            f"modalities ({', '.join(modalities)})")
        return {m: value.get(m, default) for m in modalities}
    return {m: default if value is None else value for m in modalities}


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
    cohort : {"repair", "consistent", "none"}, or per modality, optional
        Template studies only: what the cohort does to its subject maps before any pair or
        field uses them (:data:`COHORT_MAPS`, default ``"repair"``;
        :mod:`hwks_lab.studies.cohort_maps`); per modality ``{"skull": "consistent"}`` or
        the text ``"skull=consistent,face=repair"`` (a modality not named gets the default).
    leave_out_suspect : bool
        Template studies only: leave the rows whose map is still suspect after the repair
        out of the whole study (matrices, statistics, fields), listed with the reason as
        rows left out; default False (they stay, and the report names them).
    leave_out_poorly_fitted : bool
        Template studies with ``cohort`` ``consistent`` for some modality only: leave the
        rows whose map the cohort's shape model still fits worst after its second search
        (*poorly fitted*, :func:`hwks_lab.correspondence.consistent.search_again`) out of
        the whole study in the same way; default False (a warning). The list also holds
        right maps of unusual subjects: on three held-out 24-subject sample cohorts it held
        2 of the 11 skull maps over 5 mm and 1 right one, and both wrong face maps and 1
        right one (``benchmarks/README.md``, "Held-out cohorts").
    pair_maps : {"composed", "zoomout", "smoother"}, or per modality, optional
        Template studies with ``distance`` ``"maps"`` only: how each pair map is made from
        the two subject maps (:data:`hwks_lab.correspondence.template.PAIR_MAPS`, default
        ``"composed"``): composed and refined by ``refine`` steps; a whole ZoomOut run from
        the composed map (``refine`` is not used); or both, and the smoother of the two
        (:func:`hwks_lab.correspondence.map_guard.pair_leak`). Per modality as ``cohort``
        (``"skull=composed,face=smoother"``). The ZoomOut runs cost about 13x the composed
        maps (``benchmarks/README.md``, "Pair maps as ZoomOut runs from the composed map").
    """

    correspondence: object = CORRESPONDENCE
    template: object = None
    refine: int | None = None
    distance: str = DISTANCES[0]
    cohort: object = None
    leave_out_suspect: bool = False
    leave_out_poorly_fitted: bool = False
    pair_maps: object = None

    def __post_init__(self):
        if self.distance not in DISTANCES:
            raise HwksError(f"distance must be one of {', '.join(DISTANCES)}, "
                            f"got {self.distance!r}")
        if not self.through_template:
            if self.distance != DISTANCES[0]:
                raise HwksError("distance 'template' compares fields on a template: give "
                                f"correspondence='{TEMPLATE}' (got {self.correspondence!r})")
            if (self.template is not None or self.refine is not None
                    or self.pair_maps is not None):
                raise HwksError("template, refine and pair_maps choose how a template study "
                                f"maps its pairs: give correspondence='{TEMPLATE}' (got "
                                f"{self.correspondence!r})")
            if (self.cohort is not None or self.leave_out_suspect
                    or self.leave_out_poorly_fitted):
                raise HwksError("cohort, leave_out_suspect and leave_out_poorly_fitted act on "
                                f"a template study's subject maps: give correspondence="
                                f"'{TEMPLATE}' (got {self.correspondence!r})")
            return
        object.__setattr__(self, "cohort", _check_modes(
            self.cohort, "cohort", COHORT_MAPS, "skull=consistent,face=repair", "cohort maps"))
        object.__setattr__(self, "pair_maps", _check_modes(
            self.pair_maps, "pair_maps", PAIR_MAPS, "skull=composed,face=smoother", "pair maps"))
        for name in ("leave_out_suspect", "leave_out_poorly_fitted"):
            value = getattr(self, name)
            if value is not True and value is not False:
                raise HwksError(f"{name} must be True or False, got {value!r}")
        modes = self.cohort.values() if isinstance(self.cohort, dict) else [self.cohort]
        if self.leave_out_suspect and all(m == "none" for m in modes):
            raise HwksError("leave_out_suspect leaves out the maps the repair could not mend: "
                            "it needs cohort 'repair' or 'consistent', not 'none'")
        if self.leave_out_poorly_fitted and COHORT_MAPS[1] not in modes:
            raise HwksError("leave_out_poorly_fitted leaves out the maps the shape model of "
                            f"cohort '{COHORT_MAPS[1]}' fits worst: give cohort "
                            f"'{COHORT_MAPS[1]}' (for some modality; got {self.cohort!r})")
        if self.distance == DISTANCES[1] and self.refine is not None:
            raise HwksError(f"refine {self.refine!r} refines the maps of pairs; distance "
                            "'template' maps no pair (each subject is compared on the "
                            "template): leave refine out")
        if self.distance == DISTANCES[1] and self.pair_maps is not None:
            raise HwksError(f"pair_maps {self.pair_maps!r} chooses how pair maps are made; "
                            "distance 'template' maps no pair: leave pair_maps out")
        if isinstance(self.pair_maps, str):
            check_pair_maps(self.pair_maps, "pair_maps", self.refine)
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

    def cohort_modes(self, modalities) -> dict | None:
        """``{modality: cohort mode}`` of a template study (the default where ``cohort``
        names none; None for other studies), checked against the manifest's modalities."""
        if not self.through_template:
            return None
        return _modes_of(self.cohort, COHORT_MAPS[0], modalities, "cohort maps")

    def pair_map_modes(self, modalities) -> dict | None:
        """``{modality: pair maps mode}`` of a template study (the default
        ``"composed"`` where ``pair_maps`` names none; None for other studies); an error
        where ``refine`` is given and no modality has composed pair maps to refine."""
        if not self.through_template:
            return None
        modes = _modes_of(self.pair_maps, PAIR_MAPS[0], modalities, "pair maps")
        if self.refine is not None and all(v == PAIR_MAPS[1] for v in modes.values()):
            raise HwksError(f"refine {self.refine!r} refines composed pair maps; pair_maps "
                            f"{self.pair_maps!r} makes every pair map a ZoomOut run instead: "
                            "leave refine out")
        return modes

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
                "template": self.template, "refine": self.refine, "distance": self.distance,
                "cohort": self.cohort, "leave_out_suspect": self.leave_out_suspect,
                "leave_out_poorly_fitted": self.leave_out_poorly_fitted,
                "pair_maps": self.pair_maps}
