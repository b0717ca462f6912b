"""The map planners of a study: how its pairs get their maps, one registered class each.

A planner is chosen by :attr:`hwks_lab.correspondence.options.MapOptions.planner` from
:data:`PLANNERS` (:func:`planner_for`); :func:`~hwks_lab.studies.runner.run_study` calls its hooks, never the
implementations:

- ``pairwise`` (:class:`Pairwise`): one map per pair by a correspondence plugin
  (:class:`~hwks_lab.studies.tasks.PairwiseMaps`);
- ``template`` (:class:`Template`): one map per subject to a template per modality, pair maps
  composed through it, and the cohort fields on the template
  (:mod:`hwks_lab.studies.template_maps`);
- ``template-space`` (:class:`TemplateSpace`): the same subject maps, and the distances from
  the fields on the template by one matrix product, no pair map
  (:mod:`hwks_lab.studies.template_space`).

The hooks, in the order a study calls them: :meth:`MapPlanner.check` (the manifest's
modalities, before any work), ``MapPlanner.correspondence`` (whose eigenpairs are
checked), :meth:`~MapPlanner.check_study` (the planner's own inputs against the mesh and
spectrum options, before any work: a template file too coarse for ``k``), :meth:`~MapPlanner.screen` (the plugin that plans ``on_error="skip"``'s screen),
:meth:`~MapPlanner.prepare` (the per-modality map planners of the tasks, after any task of its
own), :meth:`~MapPlanner.add_tasks`, :meth:`~MapPlanner.collect` (after the tasks) and
:meth:`~MapPlanner.params` (what ``study.json`` records).
"""

from __future__ import annotations

import functools

from .._checks import check_required_k
from ..correspondence.options import CORRESPONDENCE, MapOptions
from ..manifest import require_subjects
from . import template_maps as tm
from .tasks import PairwiseMaps, resolve_correspondence


class MapPlanner:
    """Pairwise maps by one correspondence plugin; the base of every planner."""

    name = "pairwise"
    #: whether the study has pair tasks (False: the distances come from the planner's tasks)
    pairs = True

    def __init__(self, maps: MapOptions):
        self.options = maps

    def check(self, modalities) -> None:
        """Refuse, before any work, options that do not fit the manifest's modalities."""

    def check_study(self, options) -> None:
        """Refuse, before any work, inputs of the planner's own that do not fit the study's
        mesh and spectrum options (nothing here)."""

    @functools.cached_property
    def correspondence(self):
        """The correspondence plugin of the pair maps (None: no single plugin maps pairs)."""
        return self.options.plugin()

    def screen(self):
        """The correspondence the ``on_error="skip"`` screen plans its pairs with."""
        return self.correspondence

    def prepare(self, manifest, options, store, run) -> dict:
        """``{modality: map planner of the tasks}`` (:class:`~.tasks.PairwiseMaps` here)."""
        corr = self.correspondence
        return {m: PairwiseMaps(corr) for m in manifest.modalities}

    def leave_out(self, manifest, skipped: list):
        """``(manifest, skipped)`` less the rows the planner's own tasks found unusable
        (none here), those rows added to ``skipped`` with the reason."""
        return manifest, skipped

    def add_tasks(self, plan, manifest, store) -> None:
        """Add the planner's own tasks to a modality's plan (none here)."""

    def collect(self, plans, results, manifest) -> dict:
        """``{modality: what the planner's tasks gave}`` (nothing here)."""
        return {}

    def params(self, collected: dict) -> dict:
        """The entries of ``study.json``'s ``params`` that say how pairs were mapped."""
        corr = self.correspondence
        return {"correspondence": corr if isinstance(corr, str) else repr(corr)}


class Pairwise(MapPlanner):
    """One map per pair (the paper's way)."""


class Template(MapPlanner):
    """One map per subject to a template, pair maps composed through it."""

    name = "template"

    def check(self, modalities) -> None:
        self.per_modality = tm.check_template_options(self.options, modalities)
        self.cohort = self.options.cohort_modes(list(modalities))
        self.pair_maps = self.options.pair_map_modes(list(modalities))

    def check_study(self, options) -> None:
        # the pairs have no single plugin (``correspondence`` is None), but the subject maps
        # have one, whose eigenpairs are checked here, before any work
        check_required_k([resolve_correspondence(tm.TEMPLATE_CORRESPONDENCE)], options.k)
        tm.check_given_templates(self.per_modality, options)

    @property
    def correspondence(self):
        return None

    def screen(self):
        return resolve_correspondence(CORRESPONDENCE)

    def prepare(self, manifest, options, store, run) -> dict:
        planners, self.info = tm.plan_templates(
            manifest, options, store, run.scheduler, run.workers, run.progress,
            self.per_modality, self.options.refine_steps, self.cohort, self.pair_maps)
        self.planners = planners
        return planners

    def leave_out(self, manifest, skipped: list):
        """``leave_out_suspect`` and ``leave_out_poorly_fitted``: the rows whose map the
        cohort step could not mend, or that its shape model still fits worst
        (:mod:`.cohort_maps`), leave the study, each listed with the reason."""
        lists = [(attr, why) for attr, why, on in (
            ("still_suspect", "is still suspect after the cohort's repair (leave_out_suspect)",
             self.options.leave_out_suspect),
            ("poorly_fitted", "is poorly fitted by the cohort's shape model after its second "
             "search (leave_out_poorly_fitted)", self.options.leave_out_poorly_fitted)) if on]
        out, rows = [], set()
        for m, p in self.planners.items():
            for attr, why in lists:
                bad = set(getattr(p, attr))
                for i, h in enumerate(manifest.file_hashes(m)):
                    if h in bad and i not in rows:
                        rows.add(i)
                        out.append({"line": manifest.lines[i] if manifest.lines else i + 1,
                                    "subject": manifest.subjects[i], "modality": m,
                                    "file": str(manifest.meshes[m][i]), "row": i,
                                    "reason": f"its {m} template map {why}"})
        if not out:
            return manifest, skipped
        manifest = manifest.subset(i for i in range(len(manifest)) if i not in rows)
        require_subjects(manifest, 2, f"a study (after leaving out {len(out)} row(s) whose "
                                      "template map is still suspect or poorly fitted)")
        return manifest, skipped + sorted(out, key=lambda o: o["row"])

    def add_tasks(self, plan, manifest, store) -> None:
        tm.add_field_tasks(plan, manifest, store)

    def collect(self, plans, results, manifest) -> dict:
        out = {m: tm.collect_fields(plan, results, manifest.labels) for m, plan in plans.items()}
        for m, t in out.items():
            tm.warn_suspect_maps(m, t["suspect_maps"])
        return out

    def params(self, collected: dict) -> dict:
        info = self.info
        return {"correspondence": self.options.correspondence, "template": {**info, **{
            m: {**info[m], **{k: v for k, v in t.items()
                              if k not in ("template", "fields", "positions", "motions")}}
            for m, t in collected.items()}}}


class TemplateSpace(Template):
    """The template planner's subject maps; distances on the template, no pair map."""

    name = "template-space"
    pairs = False


#: every map planner, by the name
#: :attr:`~hwks_lab.correspondence.options.MapOptions.planner` gives
PLANNERS = {cls.name: cls for cls in (Pairwise, Template, TemplateSpace)}


def planner_for(maps: MapOptions) -> MapPlanner:
    """The planner that ``maps`` asks for, checked before any work."""
    return PLANNERS[maps.planner](maps)
