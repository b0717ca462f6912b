"""The descriptor registry: built-ins, presets, run-time plugins, and real entry points."""

from __future__ import annotations

import subprocess
import sys
import warnings
from importlib.metadata import distribution
from pathlib import Path

import numpy as np
import pytest

from hwks_lab import descriptors
from hwks_lab.descriptors import Descriptor
from hwks_lab.descriptors.hwks import HWKS
from hwks_lab.errors import PluginError
from hwks_lab.mesh import shapes
from hwks_lab.spectral import compute_spectrum

PLUGIN_DIR = Path(__file__).parent / "plugins"


@pytest.fixture(scope="module")
def small_spec():
    return compute_spectrum(shapes.torus(24, 12, bumps=0.5, seed=5), 30, cache=False)


def test_builtins_listed_first():
    assert descriptors.available()[:4] == ["gps", "hks", "wks", "hwks"]


def test_get_with_presets_and_parameters():
    assert descriptors.get("hwks") == HWKS(H=60, L=10)
    face = descriptors.get("HWKS", preset="face")
    assert (face.H, face.L) == (80, 30)
    assert descriptors.get("hwks", preset="skull", L=20) == HWKS(H=60, L=20)
    wks = descriptors.get("wks", energies=100)
    assert wks.energies == 100 and "energies=100" in repr(wks)
    assert descriptors.get(face) is face
    assert descriptors.get(face, L=31).L == 31 and face.L == 30
    assert descriptors.get(face, preset="skull") == HWKS(H=60, L=10)
    with pytest.raises(PluginError, match="no preset"):
        descriptors.get(face, preset="horse")


def test_unknown_name_lists_what_is_installed():
    with pytest.raises(PluginError) as err:
        descriptors.get("hkws")
    assert "installed: gps, hks, wks, hwks" in str(err.value)


def test_bad_parameters_and_presets_are_plugin_errors():
    with pytest.raises(PluginError, match="parameters:.*'H'"):
        descriptors.get("hwks", Hi=3)
    with pytest.raises(PluginError, match="presets: \\['face', 'skull'\\]"):
        descriptors.get("hwks", preset="horse")


def test_set_params_copies():
    d = descriptors.get("wks")
    e = d.set_params(grid="pyfm")
    assert d.grid == "paper" and e.grid == "pyfm" and d != e


def test_register_at_run_time(small_spec):
    @descriptors.register
    class AreaWeight(Descriptor):
        name = "test_area"
        scalar = True

        def __init__(self, scale: float = 1.0):
            self.scale = scale

        def compute(self, spectrum):
            return self.scale * np.asarray(spectrum.mass)[:, None]

    try:
        assert "test_area" in descriptors.available()
        values = descriptors.compute(small_spec, "test_area", scale=2.0)
        np.testing.assert_allclose(values[:, 0], 2.0 * small_spec.mass)
        with pytest.raises(PluginError, match="built in"):
            descriptors.register(type("Fake", (Descriptor,), {"name": "hks"}))
        with pytest.raises(PluginError, match="must subclass"):
            descriptors.register(object)
    finally:
        descriptors.unregister("test_area")
    assert "test_area" not in descriptors.available()


@pytest.fixture
def demo_plugin_installed(monkeypatch):
    """The demo package and its dist-info on sys.path, as if pip-installed; removed after."""
    monkeypatch.syspath_prepend(str(PLUGIN_DIR))
    descriptors.refresh()
    yield
    monkeypatch.undo()
    sys.modules.pop("hwks_lab_demo_plugin", None)
    descriptors.refresh()


def test_entry_point_discovery_for_real(demo_plugin_installed, small_spec):
    # the metadata really is found by importlib.metadata, not mocked
    dist = distribution("hwks-lab-demo-plugin")
    assert {ep.name for ep in dist.entry_points if ep.group == descriptors.GROUP} == {
        "demo_energy", "hwks", "demo_broken"}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        names = descriptors.available()
    messages = [str(w.message) for w in caught]
    assert any("'demo_broken'" in m and "skipped" in m for m in messages)  # broken: warns
    assert any("'hwks'" in m and "already taken" in m for m in messages)  # duplicate: warns
    assert names[:4] == ["gps", "hks", "wks", "hwks"] and "demo_energy" in names
    assert "demo_broken" not in names
    assert descriptors.get_class("hwks") is HWKS  # the built-in wins
    plugin = descriptors.get("demo_energy", power=2.0)
    assert type(plugin).__module__ == "hwks_lab_demo_plugin" and repr(plugin) == (
        "InverseEnergy(power=2.0)")
    evals, evecs = small_spec.nonzero()
    np.testing.assert_allclose(plugin.compute(small_spec)[:, 0], (evecs**2) @ evals**-2.0)
    with pytest.raises(PluginError, match="built in"):
        descriptors.register(type(plugin), name="wks")


def test_listing_is_cached_until_refresh(demo_plugin_installed):
    assert "demo_energy" in _quiet(descriptors.available)
    sys.path.remove(str(PLUGIN_DIR))
    assert "demo_energy" in _quiet(descriptors.available)  # cached listing
    descriptors.refresh()
    assert "demo_energy" not in descriptors.available()
    sys.path.insert(0, str(PLUGIN_DIR))  # what monkeypatch will remove again


def _quiet(fn):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn()


def test_importing_descriptors_stays_light():
    code = ("import sys, hwks_lab.descriptors as d; d.available(); "
            "print(sorted(m for m in ('matplotlib', 'scipy', 'pandas', 'open3d') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
