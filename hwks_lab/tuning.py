"""Choosing descriptor parameters from data: sweeps and a cross-validated choice (issue 9).

The paper picks HWKS's energy levels "after many experiments" (faces H=80, L=30; skulls
H=60, L=10). Here the same step is a tool:

1. a grid of parameter settings (for HWKS, (H, L); for any plugin, its declared
   ``tunable`` parameters);
2. for each setting, the similarity matrix of the cohort, computed from spectra and point
   maps that are prepared **once** (``engine.prepare_modality``): a setting costs only its
   descriptor fields and the field distances;
3. criteria on each matrix (:data:`CRITERIA`): identity retrieval across expressions (top-1
   accuracy and mean rank of the first same-subject row), separation of same-subject from
   different-subject similarities (ROC AUC and d'), and, where the manifest holds morph
   sequences (columns ``sequence`` and ``step``), the monotonicity of the morph curves;
4. a choice cross-validated by subject: leave-subjects-out folds; in each fold the setting is
   chosen on the training subjects' rows alone and scored on the held-out subjects' rows
   (queried against the whole gallery). No subject is ever scored with a choice made on it.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import numpy as np

from . import _json as strict_json
from . import descriptors
from ._atomic import atomic_path, write_text
from ._checks import OptionError, check_choice, check_int, check_required_k
from .correspondence.options import MapOptions
from .descriptors.hwks import HWKS, TabulatedHWKS  # noqa: F401  (TabulatedHWKS: its home moved)
from .errors import HwksError
from .manifest import read_manifest, require_subjects
from .outdir import prepare_out, releasing, run_record
from .render import CMAP
from .spectral.options import SpectrumOptions
from .stats.retrieval import score
from .studies import engine
from .studies.options import SERIAL

#: criterion -> (True if larger is better)
CRITERIA = {
    "top1": True,            # identity retrieval, top-1 accuracy
    "mean_rank": False,      # rank (1 = best) of the first row of the same subject
    "separation_auc": True,  # P(same-subject similarity > different-subject similarity)
    "separation_d": True,    # (mean_same - mean_diff) / pooled std
    "morph_tau": False,      # mean Kendall tau of similarity vs morph step (-1 = monotone)
}

#: the paper's HWKS defaults, scored beside the choice: the plugin's own presets (one home)
PAPER_DEFAULTS = HWKS.presets


# ---------------------------------------------------------------------------------------
# grids
# ---------------------------------------------------------------------------------------
def default_grid(descriptor_cls) -> list[dict]:
    """The settings a sweep visits for a plugin class: its ``default_grid()`` (HWKS: every
    (H, L) in 10, 20, ..., 90 with H != L; others: their ``tunable`` parameters over
    ``tune_values``)."""
    return descriptor_cls.default_grid()


# ---------------------------------------------------------------------------------------
# sweep and cross-validated choice
# ---------------------------------------------------------------------------------------
@dataclass
class TuneResult:
    sweep: "object"              # tidy DataFrame: one row per setting and criterion
    choice: dict                 # chosen params, scores, paper defaults, folds, subjects
    matrices: dict = field(default_factory=dict, repr=False)  # setting key -> matrix


def setting_key(params: dict) -> str:
    return json.dumps(params, sort_keys=True)


def sweep_matrices(matrix_for, base_plugin, grid, progress=True) -> dict:
    """{setting key: similarity matrix (ndarray)} for every setting of ``grid``.

    The settings come from the descriptor's own ``sweep(grid)`` (a plugin may share work
    between settings there, as HWKS does)."""
    from tqdm.auto import tqdm

    out = {}
    for params, plugin in tqdm(base_plugin.sweep(grid), desc="settings", disable=not progress):
        out[setting_key(params)] = np.asarray(matrix_for(plugin))
    return out


def cross_validate(matrices: dict, subjects, criterion: str = "top1", folds: int | None = None,
                   seed: int = 0, sequence=None, step=None) -> dict:
    """Leave-subjects-out choice of the setting; returns the folds and the held-out score.

    ``folds`` defaults to one fold per subject (leave-one-subject-out) up to 10 subjects,
    else 5. Each fold: choose on the training subjects' rows, score on the held-out rows.
    The held-out score is the mean over held-out queries (top-1 / mean rank: per query;
    the separation criteria: over the pairs touching held-out rows).
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {sorted(CRITERIA)}, got {criterion!r}")
    subjects = np.asarray(subjects)
    uniq = np.unique(subjects)
    if len(uniq) < 2:
        raise ValueError("cross-validation by subject needs at least two subjects")
    n_folds = check_folds(folds, len(uniq))
    rng = np.random.default_rng(seed)
    shuffled = rng.permutation(uniq)
    assignment = {s: i % n_folds for i, s in enumerate(shuffled)}
    keys = list(matrices)
    records = []
    for f in range(n_folds):
        test_subj = sorted(s for s, i in assignment.items() if i == f)
        test_rows = np.flatnonzero(np.isin(subjects, test_subj))
        train_rows = np.flatnonzero(~np.isin(subjects, test_subj))
        train_scores, tie_keys = [], []
        for key in keys:
            S = matrices[key]
            # the choice sees only training rows: the submatrix of training rows
            sub = S[np.ix_(train_rows, train_rows)]
            sc = score(sub, subjects[train_rows],
                       sequence=None if sequence is None else np.asarray(sequence)[train_rows],
                       step=None if step is None else np.asarray(step)[train_rows])
            train_scores.append(sc[criterion])
            tie_keys.append(_order_key(sc, criterion))
        train_scores = np.asarray(train_scores, dtype=float)
        if np.all(np.isnan(train_scores)):
            raise ValueError(f"criterion {criterion!r} is undefined on the training rows of fold {f} "
                             "(does each training subject have several rows?)")
        best = int(min(range(len(keys)), key=lambda i: tie_keys[i]))
        S = matrices[keys[best]]
        test_score = score(S, subjects, rows=test_rows, sequence=sequence, step=step)[criterion]
        records.append({"fold": f, "test_subjects": test_subj,
                        "train_subjects": sorted(set(subjects[train_rows].tolist())),
                        "chosen": json.loads(keys[best]), "train_score": float(train_scores[best]),
                        "test_score": float(test_score)})
    return {"criterion": criterion, "folds": records, "n_folds": n_folds,
            "n_subjects": int(len(uniq)), **_fold_mean([r["test_score"] for r in records])}


def _fold_mean(scores) -> dict:
    """The mean over the folds whose held-out rows could be scored, and how many those are.

    A fold that holds out only subjects with a single row has no query (top-1, mean rank)
    and no same-subject pair (separation): its score is undefined (NaN, null in JSON) and it
    does not count; when no fold can be scored, the cross-validated score is NaN, never 0.
    """
    vals = np.asarray(scores, dtype=float)
    ok = ~np.isnan(vals)
    return {"cv_score": float(vals[ok].mean()) if ok.any() else float("nan"),
            "scored_folds": int(ok.sum())}


def check_folds(folds, n_subjects: int) -> int:
    """``folds`` checked against the subjects (None: one per subject up to 10, else 5);
    a value that does not fit is refused, never replaced."""
    if folds is None:
        return n_subjects if n_subjects <= 10 else 5
    return check_int(folds, "--folds", minimum=2, maximum=n_subjects,
                     hint=f"subject folds; the manifest has {n_subjects} subjects")


def check_grid(grid, base) -> list:
    """``grid`` as a non-empty list of settings, each of which ``base`` accepts."""
    if grid is None:
        return default_grid(type(base))
    if isinstance(grid, dict) or not hasattr(grid, "__iter__") or isinstance(grid, str):
        raise OptionError(f"--grid must be a list of settings (objects), got {grid!r}")
    grid = list(grid)
    if not grid:
        raise OptionError("--grid is empty: give at least one setting, or leave it out for the "
                        "descriptor's default grid")
    for i, g in enumerate(grid):
        if not isinstance(g, dict) or not g:
            raise OptionError(f"--grid entry {i + 1} must be an object of parameters, got {g!r}")
        try:
            base.set_params(**g)
        except (TypeError, ValueError, HwksError) as exc:
            raise OptionError(f"--grid entry {i + 1} {g!r}: {' '.join(str(exc).split())}") from None
    return grid


def _order_key(scores: dict, criterion: str) -> tuple:
    """Sort key of a setting (smallest first): the criterion, then ties broken by the
    separation of same- from different-subject similarities (AUC, then d'), then by mean
    rank. Small cohorts tie often on top-1 accuracy (several settings reach 1.0); the
    separation says which of them keeps subjects furthest apart."""
    def val(name, larger):
        v = scores.get(name, np.nan)
        if v is None or np.isnan(v):
            return np.inf  # undefined: last
        return -float(v) if larger else float(v)
    primary = val(criterion, CRITERIA[criterion])
    return (primary, val("separation_auc", True), val("separation_d", True), val("mean_rank", False))


def cv_score_of(matrices_one, subjects, criterion, folds_info, sequence=None, step=None) -> float:
    """Held-out score of one fixed setting on the same folds (for the paper defaults)."""
    subjects = np.asarray(subjects)
    vals = []
    for r in folds_info["folds"]:
        rows = np.flatnonzero(np.isin(subjects, r["test_subjects"]))
        vals.append(score(matrices_one, subjects, rows=rows, sequence=sequence, step=step)[criterion])
    return _fold_mean(vals)["cv_score"]


def tidy_sweep(matrices: dict, subjects, sequence=None, step=None):
    """One row per setting and criterion, scored on all rows (the in-sample view)."""
    import pandas as pd  # heavy: loaded when a sweep is tabulated

    rows = []
    for key, S in matrices.items():
        params = json.loads(key)
        for crit, val in score(S, subjects, sequence=sequence, step=step).items():
            rows.append({**params, "setting": key, "criterion": crit, "value": val})
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------
# the whole job: prepare once, sweep, choose, write
# ---------------------------------------------------------------------------------------
def _morph_columns(manifest, n_rows):
    """Optional ``sequence`` and ``step`` columns of the manifest (morph sequences), from the
    columns a :class:`~hwks_lab.manifest.Manifest` keeps uninterpreted."""
    import pandas as pd  # heavy: loaded when the manifest has morph columns

    extra = (manifest if hasattr(manifest, "extra") else read_manifest(manifest)).extra
    if {"sequence", "step"} <= set(extra) and len(extra["sequence"]) == n_rows:
        seq = np.asarray(extra["sequence"], dtype=object)
        step = pd.to_numeric(pd.Series(extra["step"]), errors="coerce").to_numpy()
        if (seq != "").any():
            return seq, step
    return None, None


def tune(manifest, descriptor: str = "hwks", modality: str = "face", grid=None,
         criterion: str = "top1", folds=None, seed=0, weighted=False, prepared=None, *,
         mesh=None, spectrum=None, maps=None, run=None) -> TuneResult:
    """Sweep a descriptor's parameters on a cohort and choose them by cross-validation.

    ``mesh``, ``spectrum``, ``maps`` (a correspondence plugin's pairwise maps) and ``run``
    (default :data:`hwks_lab.studies.options.SERIAL`) are a study's option groups
    (:mod:`hwks_lab.studies.options`); ``prepared`` (the result of
    :func:`~hwks_lab.studies.engine.prepare_modality`) replaces them.

    Returns a :class:`TuneResult` with the tidy ``sweep`` table (one row per setting and
    criterion, scored on all rows), and ``choice``: the parameters chosen on all subjects, the
    cross-validated score of the choice procedure (leave-subjects-out), the plugin's preset
    of the modality (HWKS: the paper's defaults) scored on the same folds, the number of folds
    and subjects, and the timings that show what the sweep reused.
    """
    t0 = time.perf_counter()
    check_choice(criterion, "--criterion", sorted(CRITERIA))
    check_int(seed, "--seed", minimum=0)
    base = descriptors.for_modality(descriptor, modality)
    grid = check_grid(grid, base)
    if prepared is None:
        maps, spectrum = maps or MapOptions(), spectrum or SpectrumOptions()
        run = run or SERIAL
        check_required_k([base.set_params(**g) for g in grid] + [maps.plugin()], spectrum.k)
        manifest = manifest if hasattr(manifest, "meshes") else read_manifest(manifest)
        require_subjects(manifest, 2, "tuning")
        check_folds(folds, len(set(manifest.subjects)))
        prepared = engine.prepare_modality(manifest, modality, mesh=mesh, spectrum=spectrum,
                                           maps=maps, run=run)
    t_prepare = time.perf_counter() - t0
    subjects = np.asarray(prepared.subjects)
    sequence, step = (_morph_columns(manifest, len(subjects)) if manifest is not None
                      else (None, None))
    # the plugin's own setting for the modality (HWKS: the paper's), scored beside the choice
    defaults = dict(type(base).presets.get(modality, {}))
    if defaults and setting_key(defaults) not in {setting_key(g) for g in grid}:
        grid.append(dict(defaults))
    t1 = time.perf_counter()
    matrices = sweep_matrices(
        lambda p: engine.similarity_matrix(prepared, p, weighted=weighted).to_numpy(), base, grid,
        progress=run.progress if run is not None else True)
    t_sweep = time.perf_counter() - t1
    scores = _choice(matrices, subjects, criterion, folds, seed, sequence, step, defaults)
    table = scores.pop("_table")
    choice = _ordered({"descriptor": type(base).name, "modality": modality, **scores,
                       "settings": len(grid), "k": int(prepared.spectra[0].k),
                       "seconds": {"prepare": t_prepare, "sweep": t_sweep,
                                   "per_setting": t_sweep / max(1, len(grid))},
                       "prepare_info": prepared.info})
    return TuneResult(table, choice, matrices)


_CHOICE_ORDER = ("descriptor", "modality", "criterion", "larger_is_better", "chosen",
                 "chosen_in_sample_score", "cross_validated_score", "folds", "scored_folds",
                 "subjects", "rows", "fold_details", "settings", "k", "seconds", "prepare_info")


def _ordered(choice: dict) -> dict:
    """``choice.json``'s keys in the order every earlier version wrote them."""
    return {**{k: choice[k] for k in _CHOICE_ORDER},
            **{k: v for k, v in choice.items() if k not in _CHOICE_ORDER}}


def _choice(matrices, subjects, criterion, folds, seed, sequence, step, defaults) -> dict:
    """The scores of ``choice.json`` (and, under ``_table``, the tidy sweep)."""
    table = tidy_sweep(matrices, subjects, sequence, step)
    cv = cross_validate(matrices, subjects, criterion, folds=folds, seed=seed,
                        sequence=sequence, step=step)
    full = table[table["criterion"] == criterion].set_index("setting")["value"]
    wide = table.pivot_table(index="setting", columns="criterion", values="value", sort=False)
    best_key = min(wide.index, key=lambda key: _order_key(wide.loc[key].to_dict(), criterion))
    choice = {"criterion": criterion, "larger_is_better": CRITERIA[criterion],
              "chosen": json.loads(best_key), "chosen_in_sample_score": float(full[best_key]),
              "cross_validated_score": cv["cv_score"], "folds": cv["n_folds"],
              "scored_folds": cv["scored_folds"], "subjects": cv["n_subjects"],
              "rows": int(len(subjects)), "fold_details": cv["folds"], "_table": table}
    if defaults:
        key = setting_key(defaults)
        choice["paper_defaults"] = defaults
        choice["paper_defaults_in_sample_score"] = float(full[key])
        choice["paper_defaults_cross_validated_score"] = cv_score_of(
            matrices[key], subjects, criterion, cv, sequence, step)
    return choice


def plot_hl_heatmap(table, criterion: str, path, title=None):
    """Heatmap of a criterion over (H, L) (HWKS sweeps)."""
    import matplotlib  # heavy (with seaborn): loaded when the heatmap is drawn

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    import seaborn as sns

    sub = table[table["criterion"] == criterion]
    grid = sub.pivot_table(index="H", columns="L", values="value")
    fig, ax = plt.subplots(figsize=(7.5, 6))
    sns.heatmap(grid.sort_index(ascending=False), ax=ax, cmap=CMAP,
                cbar_kws={"label": criterion})
    ax.set_title(title or f"{criterion} over the HWKS energy levels (H, L)")
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path


TUNE_NAMES = r"sweep\.csv|choice\.json|sweep_heatmap\.png"


@releasing
def write_tune(result: TuneResult, out, force: bool = False) -> dict:
    """``sweep.csv``, ``choice.json`` and (for two-parameter sweeps) ``sweep_heatmap.png``.

    ``choice.json`` is the run's JSON: it lists the files written. The folder is checked
    (:func:`hwks_lab.outdir.prepare_out`, ``force`` as there) here and should be checked
    before tuning too, as the CLI does.
    """
    out = prepare_out(out, "tune", "choice.json", TUNE_NAMES, force=force)
    out.mkdir(parents=True, exist_ok=True)
    names = ["sweep.csv", "choice.json"]
    if {"H", "L"} <= set(result.sweep.columns):
        names.append("sweep_heatmap.png")

    def choice(pending):
        return strict_json.dumps({**result.choice, **run_record("tune", names, pending)}) + "\n"

    write_text(out / "choice.json", choice(True))  # first: a killed run can write again
    write_text(out / "sweep.csv", result.sweep.to_csv(index=False))
    files = {"sweep": str(out / "sweep.csv"), "choice": str(out / "choice.json")}
    if "sweep_heatmap.png" in names:
        plot_hl_heatmap(result.sweep, result.choice["criterion"], out / "sweep_heatmap.png")
        files["heatmap"] = str(out / "sweep_heatmap.png")
    write_text(out / "choice.json", choice(False))
    return files
