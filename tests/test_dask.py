"""Scale-out and resumption: a real Dask cluster gives the serial result exactly, and a study
killed half way resumes without recomputing what it finished."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hwks_lab.cache import ArrayCache

from test_study import K, make_cohort, study

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    return make_cohort(tmp_path_factory.mktemp("cohort"), n=5, expressions=("smile",))


@pytest.fixture(scope="module")
def serial(cohort, tmp_path_factory):
    return study(cohort, cache=ArrayCache(tmp_path_factory.mktemp("serial_cache")))


@pytest.fixture(scope="module")
def cluster():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lc = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      host="127.0.0.1", dashboard_address=None)
    yield lc
    lc.close()


def _same(a, b):
    for m in ("skull", "face"):
        assert list(a.matrices[m].index) == list(b.matrices[m].index)
        assert np.array_equal(a.matrices[m].to_numpy(), b.matrices[m].to_numpy()), m
    assert a.relationship["mantel_p"] == b.relationship["mantel_p"]


def test_local_cluster_gives_the_serial_result_exactly(cohort, serial, cluster, tmp_path, capsys):
    # by address, as `--scheduler tcp://HOST:PORT` does, with a cache of its own
    assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
    res = study(cohort, cache=ArrayCache(tmp_path), scheduler=cluster.scheduler_address,
                progress=True)
    assert res.cache["face"]["pairs_computed"] == res.cache["face"]["pairs"] > 0
    assert res.cache["skull"]["spectra_computed"] == res.cache["skull"]["meshes"]
    _same(res, serial)
    # one progress bar over the whole cohort: spectra and pairs of both modalities
    n_tasks = sum(c["meshes"] + c["pairs"] for c in res.cache.values())
    assert f"{n_tasks}/{n_tasks}" in capsys.readouterr().err


def test_prepared_maps_on_the_cluster_are_the_serial_ones(cohort, cluster, tmp_path):
    from hwks_lab import descriptors
    from hwks_lab.studies.engine import prepare_modality, similarity_matrix
    from hwks_lab.studies.options import options_from_keywords

    plugin = descriptors.get("hwks", preset="skull")
    with distributed.Client(cluster) as client:
        on_cluster = prepare_modality(cohort, "skull", **options_from_keywords(
            k=K, correspondence="identity", scheduler=client, cache=ArrayCache(tmp_path / "a"),
            progress=False))
    here = prepare_modality(cohort, "skull", **options_from_keywords(
        k=K, correspondence="identity", scheduler="serial", cache=ArrayCache(tmp_path / "b"),
        progress=False))
    for a, b in zip(on_cluster.spectra, here.spectra):
        assert np.array_equal(a.eigenvectors, b.eigenvectors)
    assert np.array_equal(similarity_matrix(on_cluster, plugin).to_numpy(),
                          similarity_matrix(here, plugin).to_numpy())


def test_threads_give_the_serial_result_exactly(cohort, serial, tmp_path):
    _same(study(cohort, cache=ArrayCache(tmp_path), scheduler="threads", workers=2), serial)


# ---------------------------------------------------------------------------------------
# killed half way, then resumed
# ---------------------------------------------------------------------------------------
SLOW_PLUGIN = '''
"""A correspondence plugin that takes its time: the identity map after a pause."""
import time

from hwks_lab.correspondence.base import Correspondence
from hwks_lab.measure import identity_map


class SlowIdentity(Correspondence):
    name = "slow_identity"
    needs_spectra = False

    def __init__(self, delay=0.25):
        self.delay = delay

    def match(self, mesh_a, spectrum_a, mesh_b, spectrum_b):
        time.sleep(self.delay)
        return identity_map(mesh_a, mesh_b)
'''


def _install_slow_plugin(site):
    # a third-party plugin found through its entry point, without installing anything
    site.mkdir()
    (site / "slowcorr.py").write_text(SLOW_PLUGIN)
    dist = site / "slowcorr-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: slowcorr\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[hwks_lab.correspondences]\nslow_identity = slowcorr:SlowIdentity\n")


def _entries(cache_root, namespace="pairs"):
    folder = cache_root / namespace
    # finished entries only: a write the kill interrupted leaves a hidden ".KEY.*.part.npz"
    return ({p.name: p.stat().st_mtime_ns for p in folder.rglob("*.npz")
             if not p.name.startswith(".")} if folder.exists() else {})


def test_killed_study_resumes_without_recomputing(tmp_path):
    manifest = make_cohort(tmp_path / "cohort", n=6, modalities=("face",))
    site, cache, out = tmp_path / "site", tmp_path / "cache", tmp_path / "out"
    _install_slow_plugin(site)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "hwks_lab.cli", "study", str(manifest), "--out", str(out),
           "-k", str(K), "--correspondence", "slow_identity", "--scheduler", "serial",
           "--cache", str(cache), "--permutations", "999", "--no-progress", "--json",
           "--block", "3"]  # tiles of up to 9 pairs: the kill lands inside one
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 90
    try:
        while len(_entries(cache)) < 4:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no pair results appeared"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    finished, spectra = _entries(cache), _entries(cache, "spectra")
    total = 6 * 5 // 2
    assert 4 <= len(finished) < total
    assert not (out / "index.html").exists()
    # restart: the same command
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    face = report["cache"]["face"]
    assert face["pairs_from_cache"] == len(finished)
    assert face["pairs_computed"] == total - len(finished)
    assert face["spectra_computed"] <= 6 - len(spectra)
    # nothing finished was written again, and the study.json of the run says the same
    after = _entries(cache)
    assert all(after[n] == t for n, t in finished.items()) and len(after) == total
    after = _entries(cache, "spectra")
    assert all(after[n] == t for n, t in spectra.items()) and len(after) == 6
    assert json.loads((out / "study.json").read_text())["cache"]["face"] == face
    # the same result as an uninterrupted run (the identity map, without the pause)
    import pandas as pd

    got = pd.read_csv(out / "face_similarity.csv", index_col=0)
    ref = study(manifest, cache=ArrayCache(tmp_path / "ref")).matrices["face"]
    assert np.array_equal(got.to_numpy(), ref.to_numpy())
    assert list(got.index) == list(ref.index)
