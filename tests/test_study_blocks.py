"""The pair phase in tiles and the template-space distance, against truths not from them.

- Tiles: a template study gives exactly the similarity of each pair computed in memory,
  pair by pair, from freshly solved spectra and maps (no cache, no tile): whatever the tile
  size (one pair per task, the rule, one tile for all), serial or on a Dask cluster.
- Template-space distance: with identity template maps (meshes sharing a topology) it is
  exactly the paper's cosine distance over the identity map; it does not depend on a
  subject's vertex order; and a study with it stays close to the identity-map study.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.stats import spearmanr

from hwks_lab.cache import ArrayCache
from hwks_lab.errors import HwksError
from hwks_lab.studies import blocks
from hwks_lab.studies.blocks import block_size, block_width, tiles

from test_template_study import K, cohort, study  # noqa: F401 - the same cohort fixture


@pytest.fixture(scope="module")
def default_run(cohort, tmp_path_factory):
    out = tmp_path_factory.mktemp("default") / "out"
    return study(cohort, out, cache=ArrayCache(tmp_path_factory.mktemp("c0")))


def _in_memory_matrix(manifest, modality, planner):
    """Each pair through today's pair task on in-memory mesh data solved without a cache."""
    from hwks_lab import descriptors
    from hwks_lab.measure import d_cosine
    from hwks_lab.studies.tasks import mesh_task, pair_task, study_options

    opts = study_options(K)
    plugin = {"hwks": descriptors.for_modality("hwks", modality)}
    md = [planner.prepare_mesh(mesh_task(str(p), h, opts, None, plugin), None)
          for p, h in zip(manifest.meshes[modality], manifest.file_hashes(modality))]
    n = len(md)
    S = np.ones((n, n))  # rows with the same file (a skull over expressions): exactly 1
    for i in range(n):
        for j in range(i + 1, n):
            if md[i].key != md[j].key:
                d = pair_task(md[i], md[j], {"hwks": "-"}, planner, None, False)
                S[i, j] = S[j, i] = d_cosine(d["distances"]["hwks"][0])
    return S


def test_block_rule_gives_several_tiles_per_worker_and_caps_the_rows():
    for n in (2, 5, 24, 140, 1000):
        for w in (1, 2, 8):
            b = block_size(n, w)
            assert 1 <= b <= 8
            side = -(-n // b)
            assert side * (side + 1) // 2 >= min(4 * w, n * (n - 1) // 2) or b == 1
    missing = {(u, v): {"x": f"{u}-{v}"} for u in range(7) for v in range(u + 1, 7)}
    grouped = tiles(missing, 3)
    assert sum(len(t) for t in grouped.values()) == len(missing)
    assert all(u // 3 == i and v // 3 == j for (i, j), t in grouped.items() for u, v in t)
    wide = tiles(missing, 2, 6)
    assert sorted(p for t in wide.values() for p in t) == sorted(missing)
    assert all(u // 2 == i and v // 6 == j for (i, j), t in wide.items() for u, v in t)


def _reads_and_tiles(n, b, w):
    """Mesh reads (rows, then the columns that are not rows) and tiles of the upper
    triangle of n files in tiles of b rows by w columns, counted from the pairs."""
    grouped = tiles({(u, v): 0 for u in range(n) for v in range(u + 1, n)}, b, w)
    reads = sum(len({u for u, _ in t} | {v for _, v in t}) for t in grouped.values())
    return reads, len(grouped)


def test_tiles_widen_where_square_ones_are_more_than_the_balance_needs_and_read_less():
    for n in (5, 24, 140, 1000):
        for w in (1, 2, 16):
            b = block_size(n, w)
            width = block_width(n, w, b)
            assert width % b == 0 and width >= b
            reads, count = _reads_and_tiles(n, b, width)
            assert count >= min(4 * w, _reads_and_tiles(n, b, b)[1])   # still balanced
    # where the row rule just balances the work, the tiles stay square
    assert block_width(24, 2, block_size(24, 2)) == block_size(24, 2) == 6
    # the paper's size, 2 workers: 8-row strips read about half the meshes square tiles do
    b = block_size(144, 2)
    square, wide = _reads_and_tiles(144, b, b)[0], _reads_and_tiles(144, b, block_width(144, 2, b))[0]
    pairs = 144 * 143 // 2
    assert b == 8 and wide / pairs < 0.16 < 0.24 < square / pairs


def test_wide_tiles_give_the_square_tiles_csvs(cohort, tmp_path, monkeypatch):
    # one worker for both (the solves' threads, and so every bit, depend on it); one-pair
    # tiles against the rule with its rows capped at 1, which widens this small cohort's
    square = study(cohort, tmp_path / "sq", cache=ArrayCache(tmp_path / "c1"), workers=1,
                   block=1)
    monkeypatch.setattr(blocks, "MAX_BLOCK", 1)
    res = study(cohort, tmp_path / "out", cache=ArrayCache(tmp_path / "c2"), workers=1)
    for m in ("skull", "face"):
        assert res.params["block"][m] == 1 and res.params["block_width"][m] > 1
        assert square.params["block_width"][m] == 1
        assert res.cache[m]["tiles"] < square.cache[m]["tiles"]
        name = f"{m}_similarity.csv"
        assert (tmp_path / "out" / name).read_bytes() == (tmp_path / "sq" / name).read_bytes()


def test_tiles_give_the_pair_by_pair_matrix_exactly(cohort, default_run, tmp_path):
    from hwks_lab.manifest import read_manifest
    from hwks_lab.studies.template_maps import TemplateMaps
    from hwks_lab.studies.tasks import study_options

    manifest = read_manifest(cohort)
    opts = study_options(K)
    for m in ("skull", "face"):
        t = default_run.params["template"][m]
        planner = TemplateMaps(opts.mesh.load(t["file"]),
                               manifest.file_hashes(m)[list(manifest.labels).index(t["row"])],
                               opts, t["refine"])
        ref = _in_memory_matrix(manifest, m, planner)
        assert np.array_equal(default_run.matrices[m].to_numpy(), ref), m


@pytest.mark.parametrize("kw", [{"block": 1}, {"block": 50},
                                {"scheduler": "processes", "workers": 2, "block": 2}])
def test_any_tile_size_and_scheduler_writes_the_same_csvs(cohort, default_run, tmp_path, kw):
    res = study(cohort, tmp_path / "out", cache=ArrayCache(tmp_path / "c"), **kw)
    for m in ("skull", "face"):
        name = f"{m}_similarity.csv"
        assert (tmp_path / "out" / name).read_bytes() == (default_run.out / name).read_bytes()
        assert res.cache[m]["pairs_computed"] == default_run.cache[m]["pairs_computed"] > 0
        assert res.params["block"][m] == kw["block"]


def test_no_resume_tiles_read_this_runs_spectra_and_give_the_same_result(cohort, default_run,
                                                                        tmp_path):
    cache = ArrayCache(tmp_path / "c")
    study(cohort, cache=cache, block=2)
    again = study(cohort, cache=cache, resume=False, block=3)
    for m in ("skull", "face"):
        assert again.cache[m]["pairs_from_cache"] == 0
        assert np.array_equal(again.matrices[m].to_numpy(), default_run.matrices[m].to_numpy())


class _Counter:
    """A tqdm-like bar that only adds up what it is told."""

    def __init__(self):
        self.n = 0

    def update(self, n=1):
        self.n += n


def test_progress_counts_every_mesh_and_every_pair(tmp_path):
    from test_study import make_cohort
    from test_study import study as identity_study

    manifest = make_cohort(tmp_path / "cohort", n=5)
    bar = _Counter()
    res = identity_study(manifest, cache=ArrayCache(tmp_path / "c"), progress=bar, block=2)
    assert bar.n == 2 * 5 + 2 * (5 * 4 // 2)      # 10 mesh tasks and 20 pairs, in 3x2 tiles
    assert sum(c["pairs_computed"] for c in res.cache.values()) == 20
    # files 0..4 in tiles of 2: (0,0) reads 0 and 1; (0,1) 0-3; (0,2) 0, 1, 4; (1,1) 2, 3;
    # (1,2) 2, 3, 4; (2,2) has no pair
    assert res.cache["face"]["tiles"] == 5 and res.cache["face"]["tile_meshes_read"] == 14


@pytest.mark.parametrize("kw, message", [
    ({"block": 0}, "block must be"), ({"block": 2.5}, "block must be"),
    ({"distance": "euclid"}, "distance must be one of"),
    ({"distance": "template", "correspondence": "zoomout"}, "correspondence='template'"),
])
def test_bad_block_and_distance_are_refused_before_any_work(cohort, tmp_path, kw, message):
    with pytest.raises(HwksError, match=message):
        study(cohort, tmp_path / "out", cache=ArrayCache(tmp_path / "c"), **kw)
    assert not (tmp_path / "out").exists() and not (tmp_path / "c").exists()


# ---------------------------------------------------------------------------------------
# the template-space distance
# ---------------------------------------------------------------------------------------
def _fields(cohort, modality="face", n=4):
    from hwks_lab import descriptors
    from hwks_lab.measure import descriptor_field
    from hwks_lab.manifest import read_manifest
    from hwks_lab.studies.tasks import study_options

    manifest = read_manifest(cohort)
    opts = study_options(K)
    plugin = descriptors.for_modality("wks", modality)  # a vector field (d > 1)
    out = []
    for path in manifest.meshes[modality][:n]:
        mesh = opts.mesh.load(path)
        spec = opts.spectrum.compute(mesh, False)
        out.append((mesh, spec, descriptor_field(plugin, spec, mesh)))
    return out


@pytest.mark.parametrize("weighted", [False, True])
def test_template_space_is_the_papers_distance_under_identity_maps(cohort, weighted):
    from hwks_lab.correspondence.template import identity_template_map
    from hwks_lab.measure import field_distance
    from hwks_lab.studies.template_space import template_space_distances, unit_field

    rows = _fields(cohort)
    w = [s.mass if weighted else None for _, s, _ in rows]
    U = np.stack([unit_field(F, identity_template_map(m), wi) for (m, _, F), wi in zip(rows, w)])
    D = template_space_distances(U)
    ident = np.arange(rows[0][0].n_vertices)
    for i in range(len(rows)):
        for j in range(len(rows)):
            ref = 0.0 if i == j else field_distance(rows[i][2], rows[j][2], ident, ident,
                                                    w[i], w[j])[0]
            assert D[i, j] == pytest.approx(ref, abs=1e-12)
    assert np.array_equal(D, D.T) and D[np.triu_indices(len(D), 1)].min() > 1e-4


def test_template_space_does_not_depend_on_a_subjects_vertex_order(cohort):
    from hwks_lab.correspondence.template import TemplateMap, identity_template_map
    from hwks_lab.studies.template_space import template_space_distances, unit_field

    rows = _fields(cohort, n=3)
    U = [unit_field(F, identity_template_map(m)) for m, _, F in rows]
    n = rows[1][0].n_vertices
    perm = np.random.default_rng(0).permutation(n)      # new vertex i = old vertex perm[i]
    inv = np.empty(n, dtype=np.int64)
    inv[perm] = np.arange(n)
    renumbered = TemplateMap(perm.copy(), inv, {})  # template vertex t -> new vertex inv[t]
    U2 = [U[0], unit_field(rows[1][2][perm], renumbered), U[2]]
    assert np.allclose(template_space_distances(np.stack(U2)),
                       template_space_distances(np.stack(U)), atol=1e-13)


def test_template_space_study_is_close_to_the_identity_study(cohort, tmp_path):
    cache = ArrayCache(tmp_path / "c")
    res = study(cohort, tmp_path / "out", cache=cache, distance="template")
    ident = study(cohort, cache=cache, correspondence="identity")
    for m in ("skull", "face"):
        assert res.cache[m]["pairs_computed"] == 0 and res.cache[m]["pairs_from_cache"] == 0
        a = res.matrices[m].to_numpy()
        assert np.array_equal(a, a.T) and np.all(np.diag(a) == 1.0)
        off = ~np.eye(len(a), dtype=bool)
        b = ident.matrices[m].to_numpy()
        # an approximation of the paper's measure through ZoomOut template maps: measured
        # rho 0.90 (faces) here, the maps distance's own test asks 0.9; mean abs(dD) as there
        # (a third of the mean: the skull vault's maps slide by about one vertex)
        assert spearmanr(a[off], b[off]).statistic > 0.85, m
        da, db = 1 / a[off] - 1, 1 / b[off] - 1
        assert np.abs(da - db).mean() < db.mean() / 3, m
        got = pd.read_csv(tmp_path / "out" / f"{m}_similarity.csv", index_col=0).to_numpy()
        assert np.allclose(got, a, rtol=0, atol=1e-15)
    assert res.params["distance"] == "template"
