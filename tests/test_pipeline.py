"""One pipeline: option objects, the shared pair path, identity as a plugin, descriptors per
modality, several descriptors in one study, sweeps as a capability and the thread policy."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from hwks_lab import correspondence as corr
from hwks_lab import descriptors
from hwks_lab.cache import ArrayCache
from hwks_lab.errors import HwksError, PluginError

from test_study import K, make_cohort, study

BUILTINS = ("hwks", "hks", "wks", "gps")


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    return make_cohort(tmp_path_factory.mktemp("cohort"), n=4, expressions=("smile",))


class CountingIdentity(corr.Correspondence):
    """The identity map, counting how often a map is asked for."""

    name = "counting_identity"
    needs_spectra = False
    cached = False
    calls = 0

    def __init__(self):
        pass

    def match(self, mesh_a, spectrum_a, mesh_b, spectrum_b):
        type(self).calls += 1
        return corr.get("identity").match(mesh_a, None, mesh_b, None)


class SquaredGPS(descriptors.Descriptor):
    """A third-party descriptor: the squares of the first eight scaled eigenfunctions."""

    name = "test_squared_gps"

    def __init__(self, n: int = 8):
        self.n = n

    def compute(self, spectrum):
        evals, evecs = spectrum.nonzero()
        return evecs[:, :self.n] ** 2 / np.sqrt(evals[:self.n])


@pytest.fixture
def plugins():
    descriptors.register(SquaredGPS)
    corr.register(CountingIdentity)
    CountingIdentity.calls = 0
    yield
    descriptors.unregister("test_squared_gps")
    corr.unregister("counting_identity")


# -- option objects -------------------------------------------------------------------
def test_option_objects_refuse_bad_values_by_name():
    from hwks_lab.mesh import MeshOptions
    from hwks_lab.spectral import DEFAULT_K, SpectrumOptions

    assert SpectrumOptions().k == DEFAULT_K == 300
    with pytest.raises(HwksError, match="components .* 'biggest'"):
        MeshOptions(components="biggest")
    with pytest.raises(HwksError, match="k must be a positive integer, got 0"):
        SpectrumOptions(k=0)
    with pytest.raises(HwksError, match="laplacian must be one of .* 'umbrella'"):
        SpectrumOptions(laplacian="umbrella")


@pytest.mark.parametrize("verb", ["similarity", "tune", "study", "spectrum", "morph"])
def test_every_verb_takes_the_same_option_groups(verb):
    from hwks_lab.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "verb").choices[verb]
    flags = {s for a in sub._actions for s in a.option_strings}
    assert {"-k", "--laplacian", "--mass", "--solver", "--threads", "--cache", "--no-cache",
            "--no-cleanup", "--components", "--normalize-area"} <= flags


# -- the pair path ----------------------------------------------------------------------
def test_identity_is_a_registered_plugin(cohort):
    from hwks_lab.mesh.shapes import icosphere

    assert "identity" in corr.available()
    a, b = icosphere(1), icosphere(2)
    with pytest.raises(HwksError, match="equal vertex counts"):
        corr.get("identity").match(a, None, b, None)


def test_compare_pair_does_not_depend_on_the_order(cohort):
    from hwks_lab.measure import PairSide, compare_pair
    from hwks_lab.manifest import read_manifest
    from hwks_lab.spectral import SpectrumOptions
    from hwks_lab.mesh import MeshOptions

    m = read_manifest(cohort)
    meshes = [MeshOptions().load(p) for p in m.meshes["face"][:2]]
    sides = []
    for mesh in meshes:
        spec = SpectrumOptions(k=K).compute(mesh, cache=False)
        sides.append(PairSide(mesh, spec, {"hks": descriptors.get("hks").compute(spec)}))
    pq = compare_pair(sides[0], sides[1], "identity").distances["hks"]
    qp = compare_pair(sides[1], sides[0], "identity").distances["hks"]
    assert pq[0] == qp[0] and (pq[1], pq[2]) == (qp[2], qp[1]) and pq[0] > 0


def test_descriptor_for_modality():
    assert descriptors.for_modality("hwks", "skull") == descriptors.get("hwks", preset="skull")
    assert descriptors.for_modality("hwks", "face") == descriptors.get("hwks", preset="face")
    assert descriptors.for_modality("hks", "skull") == descriptors.get("hks")  # no such preset
    with pytest.raises(PluginError, match="no preset 'skull'"):
        descriptors.for_modality("hks", "skull", preset="skull")  # an explicit one must exist
    with pytest.raises(PluginError, match="named twice: hks"):
        descriptors.parse_names("hks,wks,hks")


# -- study --descriptor X ---------------------------------------------------------------
@pytest.mark.parametrize("name", BUILTINS + ("test_squared_gps",))
def test_study_works_for_every_descriptor(name, cohort, tmp_path, plugins):
    from hwks_lab.measure import similarity
    from hwks_lab.manifest import read_manifest

    res = study(cohort, descriptor=name, cache=ArrayCache(tmp_path))
    m = read_manifest(cohort)
    for modality, S in res.matrices.items():
        # any pair of a study is reproduced from Python by similarity() with its options
        got = similarity(m.meshes[modality][1], m.meshes[modality][3], name, "identity",
                         modality=modality, k=K, cache=False)
        assert S.iloc[1, 3] == pytest.approx(got.similarity, rel=1e-12)
        assert S.iloc[1, 3] < 1.0


# -- several descriptors ----------------------------------------------------------------
def _top1(S, subjects):
    subjects = np.asarray(subjects)
    hits = []
    for i in range(len(S)):
        others = [j for j in range(len(S)) if j != i]
        if (subjects[others] == subjects[i]).any():
            hits.append(subjects[others[int(np.argmax(S[i, others]))]] == subjects[i])
    return float(np.mean(hits)) if hits else None


def test_several_descriptors_equal_single_runs_bit_for_bit(cohort, tmp_path, plugins):
    from hwks_lab.manifest import read_manifest

    names = list(BUILTINS) + ["test_squared_gps"]
    out = tmp_path / "out"
    multi = study(cohort, out, descriptor=",".join(names), correspondence="counting_identity",
                  cache=ArrayCache(tmp_path / "multi"))
    m = read_manifest(cohort)
    n_pairs = sum(c["pairs"] for c in multi.cache.values())
    assert CountingIdentity.calls == n_pairs  # each map once, for every descriptor
    assert all(c["spectra_computed"] == c["meshes"] for c in multi.cache.values())
    table = pd.read_csv(out / "descriptors.csv")
    assert list(table["descriptor"]) == names
    html = (out / "index.html").read_text()
    for name in names:
        # a fresh cache: the single run computes everything again
        single = study(cohort, descriptor=name, correspondence="identity",
                       cache=ArrayCache(tmp_path / f"single_{name}"))
        row = table.set_index("descriptor").loc[name]
        for modality in ("skull", "face"):
            S = pd.read_csv(out / name / f"{modality}_similarity.csv", index_col=0).to_numpy()
            assert np.array_equal(S, single.matrices[modality].to_numpy()), (name, modality)
            assert row[f"{modality}_top1"] == pytest.approx(_top1(S, m.subjects))
            assert f'src="{name}/figures/heatmap_{modality}.png"' in html
        assert (out / name / "relationship.json").is_file()
        assert row["mantel_r"] == single.relationship["mantel_r"]
        assert row["mantel_p"] == single.relationship["mantel_p"]
        assert row["seconds"] >= 0
        assert f"<td>{name}</td>" in html
    # the folder is the study's: a second run writes it again without --force
    again = study(cohort, out, descriptor=",".join(names), cache=ArrayCache(tmp_path / "multi"),
                  correspondence="counting_identity")
    assert all(c["pairs_computed"] == 0 for c in again.cache.values())


def test_study_verb_with_a_third_party_plugin_and_several_descriptors(cohort, tmp_path):
    import os
    from pathlib import Path

    plugin_dir = Path(__file__).parent / "plugins"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir),
                                                        os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "hwks_lab.cli", "study", str(cohort), "--out",
                        str(out), "-k", str(K), "--correspondence", "identity", "--scheduler",
                        "serial", "--permutations", "99", "--cache", str(tmp_path / "c"),
                        "--descriptor", "hks,demo_energy", "--no-progress"],
                       capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    assert list(pd.read_csv(out / "descriptors.csv")["descriptor"]) == ["hks", "demo_energy"]
    assert (out / "demo_energy" / "face_similarity.csv").is_file()


# -- sweeps -----------------------------------------------------------------------------
def test_sweep_is_a_descriptor_capability(cohort):
    from hwks_lab.mesh import MeshOptions
    from hwks_lab.spectral import SpectrumOptions
    from hwks_lab.manifest import read_manifest

    mesh = MeshOptions().load(read_manifest(cohort).meshes["face"][0])
    spec = SpectrumOptions(k=K).compute(mesh, cache=False)
    grid = [{"H": 20, "L": 10}, {"H": 10, "L": 25}]
    for base in (descriptors.get("hwks"), descriptors.get("hks")):
        for params, plugin in base.sweep(grid if base.name == "hwks" else [{"time_index": 3}]):
            np.testing.assert_allclose(plugin.compute(spec),
                                       base.set_params(**params).compute(spec), rtol=1e-10)
    assert len(type(descriptors.get("hwks")).default_grid()) == 72


# -- the thread policy ------------------------------------------------------------------
def test_thread_policy(monkeypatch):
    from hwks_lab import _threads

    monkeypatch.delenv(_threads.THREADS_ENV, raising=False)
    monkeypatch.setattr(_threads, "cores", lambda: 8)
    monkeypatch.setattr(_threads, "idle_cores", lambda: 8.0)  # an idle machine
    assert _threads.solve_threads() == 8                  # a single solve: every core
    assert _threads.solve_threads(workers=3) == 2         # W workers: cores // W
    assert _threads.solve_threads(workers=16) == 1
    assert _threads.solve_threads(3, workers=4) == 3      # explicit wins
    monkeypatch.setenv(_threads.THREADS_ENV, "5")
    assert _threads.solve_threads(workers=4) == 5         # the environment wins over the policy
    assert _threads.solve_threads(2) == 2                 # and an explicit setting over both
    monkeypatch.setenv(_threads.THREADS_ENV, "many")
    with pytest.raises(HwksError, match="HWKS_LAB_THREADS must be a positive integer"):
        _threads.solve_threads()
