"""DescriptorExplorer: pick a descriptor plugin, tune its parameters, watch the mesh recolour.

The plugin's constructor parameters become controls (sliders for 1-based grid indices such
as HWKS's ``H`` and ``L`` or HKS's ``time_index`` and for other tunable integers, boxes for
counts and numbers, check boxes for flags); every change rebuilds the plugin with ``set_params`` and recomputes it from the
spectrum computed once (and cached on disk), so only the descriptor's matrix products run.
Beside the mesh, a plot of the spectral filters shows which eigenvalues the parameters weigh.
"""

from __future__ import annotations

import time

import numpy as np
import ipywidgets as W

from .. import descriptors
from ..render import CMAP
from ..spectral import compute_spectrum
from .filters import figure_png, filter_figure, spectral_filters
from .viewer import MeshViewer

#: parameter names that are counts of a grid (the range of the index sliders)
COUNT_NAMES = ("times", "energies", "n_energies", "N", "n", "n_times")


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_index(name: str) -> bool:
    return name in ("H", "L") or name.endswith("_index") or name == "index"


def _grid_count(params: dict) -> int:
    for name in COUNT_NAMES:
        v = params.get(name)
        if _is_int(v):
            return int(v)
        if isinstance(v, (list, tuple, np.ndarray)) and len(v) > 0:
            return len(v)
    return 100


def _registry(registry):
    return descriptors if registry is None else registry


class DescriptorExplorer(W.HBox):
    """A mesh viewer driven by a descriptor plugin and its parameters.

    Parameters
    ----------
    mesh : Mesh
    spectrum : Spectrum or None
        None computes ``k`` eigenpairs with :func:`hwks_lab.spectral.compute_spectrum`
        (cached on disk, so that a second explorer on the same mesh starts at once).
    descriptor : str
        Plugin shown first (any name in ``hwks_lab.descriptors.available()``).
    preset : str or None
        Preset of that plugin (HWKS: ``"face"`` or ``"skull"``).
    registry : module or object with ``available()`` and ``get(name, preset=None, **params)``
        Where plugins come from (default :mod:`hwks_lab.descriptors`).
    continuous_update : bool or None
        Recolour while a slider is dragged (None: only below 50k vertices).

    Attributes
    ----------
    viewer : MeshViewer
    plugin : the current Descriptor instance
    values : (n,) the field shown
    controls : dict name -> widget
    """

    def __init__(self, mesh, spectrum=None, *, k: int = 100, descriptor: str = "hwks",
                 preset: str | None = None, registry=None, cmap: str = CMAP,
                 width: int = 460, height: int = 380, cache="default",
                 continuous_update: bool | None = None):
        self.registry = _registry(registry)
        if spectrum is None:
            spectrum = compute_spectrum(mesh, min(k, mesh.n_vertices - 1), cache=cache)
        self.mesh = mesh
        self.spectrum = spectrum
        self.continuous_update = (mesh.n_vertices <= 50_000 if continuous_update is None
                                  else continuous_update)
        self.viewer = MeshViewer(mesh, None, cmap=cmap, width=width, height=height)
        names = list(self.registry.available())
        if descriptor not in names:
            descriptor = names[0]
        self.plugin_menu = W.Dropdown(options=names, value=descriptor, description="descriptor")
        self.preset_menu = W.Dropdown(options=["(defaults)"], value="(defaults)",
                                      description="preset")
        self.column = W.IntSlider(value=1, min=1, max=1, description="column",
                                  continuous_update=self.continuous_update)
        self.controls_box = W.VBox()
        self.status = W.HTML()
        self.filter_plot = W.Image(format="png", layout=W.Layout(width="420px"))
        self.controls: dict = {}
        self.plugin = None
        self.values = None
        self._field = None
        self._updating = False
        self.last_seconds = 0.0
        side = W.VBox([self.plugin_menu, self.preset_menu, self.controls_box, self.column,
                       self.status, self.filter_plot], layout=W.Layout(width="440px"))
        super().__init__([self.viewer, side])
        self.add_class("hwks-descriptor-explorer")
        self.plugin_menu.observe(self._on_plugin, names="value")
        self.preset_menu.observe(self._on_preset, names="value")
        self.column.observe(lambda _: self._show_column(), names="value")
        self.select(descriptor, preset)

    def refresh_plugins(self) -> None:
        """Re-read the registry (plugins registered after the explorer was built)."""
        self._updating = True
        try:
            self.plugin_menu.options = list(self.registry.available())
        finally:
            self._updating = False

    # -- building controls ---------------------------------------------------------------
    def select(self, name: str, preset: str | None = None) -> None:
        """Show plugin ``name`` (with ``preset``): rebuild the controls and recolour."""
        self._updating = True
        try:
            if self.plugin_menu.value != name:
                self.plugin_menu.value = name
            plugin = self.registry.get(name, preset=preset)
            presets = sorted(getattr(type(plugin), "presets", {}) or {})
            self.preset_menu.options = ["(defaults)"] + presets
            self.preset_menu.value = preset if preset in presets else "(defaults)"
            self._build_controls(plugin)
        except Exception as exc:
            self._error(exc)
            return
        finally:
            self._updating = False
        self.update()

    def _build_controls(self, plugin) -> None:
        params = plugin.get_params()
        tunable = getattr(type(plugin), "tunable", {}) or {}
        count = _grid_count(params)
        if not any(n in params for n in COUNT_NAMES):
            # no grid: integer parameters index eigenpairs (a band of them, say)
            count = len(self.spectrum.nonzero()[0])
        cu = self.continuous_update
        controls = {}
        for name, value in params.items():
            tip = tunable.get(name, name)
            slider = _is_index(name) or (name in tunable and name not in COUNT_NAMES
                                         and _is_int(value))
            if slider:
                # an unset index (HKS over all its times) is set: the explorer shows one field
                v = int(value) if _is_int(value) else (count + 1) // 2
                c = W.IntSlider(value=min(max(v, 1), count), min=1, max=count, description=name,
                                continuous_update=cu, tooltip=tip)
            elif isinstance(value, bool):
                c = W.Checkbox(value=value, description=name, tooltip=tip, indent=False)
            elif _is_int(value):
                c = W.BoundedIntText(value=int(value), min=1, max=10_000, description=name,
                                     tooltip=tip)
            elif isinstance(value, (float, np.floating)):
                c = W.FloatText(value=float(value), description=name, tooltip=tip)
            else:
                continue  # None, lists, objects: the plugin's default is kept
            c.observe(self._on_control, names="value")
            controls[name] = c
        self.controls = controls
        self._fixed = {n: v for n, v in params.items() if n not in controls}
        self.controls_box.children = tuple(controls.values())

    def params(self) -> dict:
        """The parameters the controls set (plus the plugin's fixed ones)."""
        out = dict(self._fixed)
        out.update({n: c.value for n, c in self.controls.items()})
        return out

    # -- events ----------------------------------------------------------------------------
    def _on_plugin(self, change) -> None:
        if not self._updating:
            self.select(change["new"])

    def _on_preset(self, change) -> None:
        if self._updating:
            return
        preset = None if change["new"] == "(defaults)" else change["new"]
        self.select(self.plugin_menu.value, preset)

    def _on_control(self, change) -> None:
        if self._updating:
            return
        count_names = [n for n in COUNT_NAMES if n in self.controls]
        if change["owner"] in [self.controls[n] for n in count_names]:
            self._updating = True
            for n, c in self.controls.items():
                if _is_index(n):
                    c.max = int(change["new"])
            self._updating = False
        self.update()

    def update(self) -> None:
        """Recompute the descriptor with the controls' parameters and recolour."""
        t0 = time.perf_counter()
        try:
            name = self.plugin_menu.value
            get_class = getattr(self.registry, "get_class", None)
            cls = get_class(name) if callable(get_class) else type(self.registry.get(name))
            self.plugin = cls(**self.params())
            field = np.asarray(self.plugin.compute(self.spectrum), dtype=np.float64)
            self._field = field.reshape(field.shape[0], -1)  # (n, d)
        except Exception as exc:
            self._error(exc)
            return
        self._updating = True
        d = self._field.shape[1]
        self.column.max = d
        self.column.layout.display = None if d > 1 else "none"
        self._updating = False
        self._show_column()
        self.last_seconds = time.perf_counter() - t0
        self.status.value = (f"<span style='color:#555'>{self.plugin!r}: "
                             f"{self._field.shape[0]} x {d}, {1000 * self.last_seconds:.0f} ms</span>")
        self._plot_filters()

    def _show_column(self) -> None:
        if self._field is None:
            return
        j = min(self.column.value, self._field.shape[1]) - 1
        self.values = self._field[:, j]
        label = self.plugin_menu.value + (f" column {j + 1}" if self._field.shape[1] > 1 else "")
        self.viewer.set_values(self.values, label=label)

    def _plot_filters(self) -> None:
        try:
            evals, curves = spectral_filters(self.plugin, self.spectrum)
            lam = np.geomspace(evals.min(), evals.max(), 400)  # smooth lines between the points
            _, dense = spectral_filters(self.plugin, self.spectrum, at=lam)
            fig = filter_figure(evals, curves, dense=(lam, dense),
                                title=f"spectral filters of {self.plugin.name}")
            self.filter_plot.value = figure_png(fig)
        except Exception as exc:  # the plot is an aid; the colours stay
            self.status.value += f"<br><span style='color:#a60'>no filter plot: {exc}</span>"

    def _error(self, exc) -> None:
        self.status.value = (f"<span class='hwks-error' style='color:#b00'>"
                             f"{type(exc).__name__}: {exc}</span>")
