"""Every option default has one home: the CLI, the option objects and the functions read it.

Each test compares what a user meets (a ``--help`` default, a signature's default, an option
object's field) with the one constant it must come from, so that a second copy written
anywhere, or a literal typed instead of the constant, makes it fail.
"""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

import hwks_lab
from hwks_lab.cli import build_parser
from hwks_lab.correspondence import template as tp
from hwks_lab.correspondence.options import CORRESPONDENCE, DISTANCES, MapOptions
from hwks_lab.descriptors.hwks import HWKS
from hwks_lab.errors import HwksError
from hwks_lab.spectral.options import DEFAULT_K, SpectrumOptions
from hwks_lab.stats import covariation as cv
from hwks_lab.stats import mantel
from hwks_lab.stats.options import PERMUTATIONS, RESAMPLES, SEED, StatsOptions
from hwks_lab.studies import options as run_options
from hwks_lab.studies import template_maps as tm
from hwks_lab.studies.options import RunOptions, options_from_keywords

PACKAGE = Path(hwks_lab.__file__).parent


def _verb(name):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "verb")
    return sub.choices[name]


def _default(verb, dest):
    return next(a for a in _verb(verb)._actions if a.dest == dest).default


def _help(verb, dest):
    return next(a for a in _verb(verb)._actions if a.dest == dest).help


def _sig_default(func, name):
    return inspect.signature(func).parameters[name].default


def test_statistics_defaults_have_one_home():
    assert StatsOptions() == StatsOptions(PERMUTATIONS, RESAMPLES, SEED)
    assert (_default("study", "permutations"), _default("study", "resamples"),
            _default("study", "seed")) == (PERMUTATIONS, RESAMPLES, SEED)
    assert str(PERMUTATIONS) in _help("study", "permutations")
    for func in (mantel.mantel, mantel.relationship, mantel.partial_mantel, cv.pls, cv.rv):
        assert _sig_default(func, "permutations") == PERMUTATIONS, func.__name__
    for func in (mantel.bootstrap, mantel.relationship):
        assert _sig_default(func, "resamples") == RESAMPLES, func.__name__
    assert cv.PERMUTATIONS is PERMUTATIONS


def test_no_permutation_count_is_written_as_a_literal():
    """999 is written once, in stats/options.py; anywhere else it is a second home."""
    homes = [str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py")
             if re.search(r"(?<![\d.])999(?![\d.])", p.read_text())]
    assert homes == [str(Path("stats") / "options.py")]


def test_refine_default_has_one_home():
    assert tp.DEFAULT_REFINE == 1
    assert MapOptions(correspondence="template").refine_steps == tp.DEFAULT_REFINE
    for func in (tp.composed_map, tp.refine_composed):
        name = "refine" if "refine" in inspect.signature(func).parameters else "steps"
        assert _sig_default(func, name) == tp.DEFAULT_REFINE, func.__name__
    assert _sig_default(tm.TemplateMaps.__init__, "refine") == tp.DEFAULT_REFINE
    assert _default("study", "refine") is None  # None: the options' default, not a copy
    assert f"default {tp.DEFAULT_REFINE}" in _help("study", "refine")
    assert not hasattr(tm, "STUDY_REFINE")


def test_pair_maps_default_has_one_home():
    default = tp.PAIR_MAPS[0]
    assert default == "composed"
    assert MapOptions(correspondence="template").pair_map_modes(["face"]) == {"face": default}
    assert _sig_default(tp.composed_map, "pair_maps") == default
    assert _sig_default(tm.TemplateMaps.__init__, "pair_maps") == default
    assert _default("study", "pair_maps") is None  # None: the options' default, not a copy
    assert "composed (default" in _help("study", "pair_maps")
    # refine refines the composed candidate of smoother pair maps: accepted there
    assert MapOptions(correspondence="template", pair_maps="smoother", refine=2).refine == 2


def test_map_and_run_defaults_have_one_home():
    assert _default("study", "correspondence") == CORRESPONDENCE == MapOptions().correspondence
    assert _default("study", "distance") == DISTANCES[0] == MapOptions().distance
    assert _default("study", "scheduler") == run_options.SCHEDULER == RunOptions().scheduler
    assert _default("study", "on_error") == RunOptions().on_error
    assert tm.TEMPLATE_CORRESPONDENCE == CORRESPONDENCE
    assert _default("study", "k") == DEFAULT_K == SpectrumOptions().k


def test_modalities_and_presets_have_one_home():
    from hwks_lab import manifest, tuning
    from hwks_lab.studies import covariation_report, covariation_study

    assert covariation_study.MODALITIES is manifest.MODALITIES
    assert covariation_report.MODALITIES is manifest.MODALITIES
    assert tuning.PAPER_DEFAULTS is HWKS.presets
    text = (PACKAGE / "widgets" / "covariation_panel.py").read_text()
    assert "MODALITIES = (" not in text and "from ..manifest import MODALITIES" in text


def test_no_module_compares_a_name_with_template():
    """The map planner comes from the planner registry, never from a string comparison."""
    pattern = re.compile(r"""[=!]=\s*["']template["']|["']template["']\s*[=!]=""")
    hits = [str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py")
            if pattern.search(p.read_text())]
    assert hits == []


@pytest.mark.parametrize("make, message", [
    (lambda: StatsOptions(permutations=0), "--permutations must be an integer from 1 to 100000"),
    (lambda: StatsOptions(seed=-1), "--seed must be an integer >= 0"),
    (lambda: StatsOptions(frame="head"), "frame must be one of skull, face"),
    (lambda: MapOptions(distance="euclid"), "distance must be one of maps, template"),
    (lambda: MapOptions(refine=1), "correspondence='template'"),
    (lambda: MapOptions("template", refine=-1), "refine must be"),
    (lambda: RunOptions(on_error="ignore"), "--on-error must be one of stop, skip"),
    (lambda: RunOptions(block=0), "block must be"),
    (lambda: RunOptions(workers=0), "--workers must be"),
    (lambda: RunOptions(threads=0), "--threads"),
    (lambda: options_from_keywords(permutationz=9), "unknown study option"),
])
def test_each_option_object_refuses_a_bad_value_when_made(make, message):
    with pytest.raises(HwksError, match=re.escape(message)):
        make()


def test_threads_accept_auto_and_keywords_sort_into_groups():
    assert RunOptions(threads="auto").threads == RunOptions(threads=None).threads == "auto"
    groups = options_from_keywords(("weighted",), k=50, refine=0, correspondence="template",
                                   seed=3, scheduler="serial", weighted=True)
    assert groups["spectrum"] == SpectrumOptions(k=50)
    assert groups["maps"] == MapOptions("template", refine=0)
    assert groups["stats"] == StatsOptions(seed=3)
    assert groups["run"].scheduler == "serial" and groups["weighted"] is True
    assert "mesh" not in groups


def test_the_prediction_frame_is_a_statistics_option_from_keywords_and_the_cli():
    """``frame`` (issue 25) sorts into StatsOptions, and ``--frame`` of the study verb reaches it."""
    import argparse

    from hwks_lab.cli import study_verbs, stats_options_from_args

    assert options_from_keywords(frame="skull")["stats"] == StatsOptions(frame="skull")
    sub = argparse.ArgumentParser().add_subparsers(dest="verb")
    study_verbs.register(sub)
    args = sub.choices["study"].parse_args(["manifest.csv", "--out", "o", "--frame", "face"])
    assert stats_options_from_args(args) == StatsOptions(frame="face")
    assert stats_options_from_args(sub.choices["study"].parse_args(["m.csv", "--out", "o"])).frame is None
