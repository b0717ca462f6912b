"""JupyterLab widgets: mesh viewer, descriptor explorer, correspondence view, morph studio,
cohort dashboard with its covariation and skull to face panels. These are the only modules
that import ipywidgets and pythreejs; ``import hwks_lab`` does not load them.

Why pythreejs and not an anywidget viewer with a bundled three.js: pythreejs 2.4.2 (three.js
r97) does every part here well enough. An indexed ``BufferGeometry`` of 100k vertices shows in
a few seconds, a recolour swaps one 8-bit colour array in place, ``OrbitControls`` orbit and
zoom, and ``morphAttributes`` with an ``AnimationClip`` play a morph in the browser with no
Python loop. It works with jupyterlab_widgets 3.0.17 in JupyterLab 4.6. What it needs care
with: light objects (a light under the camera fails with "t.on is not a function", a
directional or point light fails to sync with ipywidgets 8), so the views are shaded by a
headlight in a ShaderMaterial (``shading.py``). The one thing pythreejs cannot do, send the
view's pixels back, is a few lines of anywidget (``screenshot.py``). A full anywidget viewer
would need a three.js bundle vendored into the package (no CDN is reachable
here) and its own orbit, morph and colour code, for no gain measured here.

Browser timings for a 100k-vertex, 200k-face mesh (JupyterLab 4.6, headless Chromium with
software WebGL, 2 shared cores, ``tests/test_browser.py``): Run All to the first drawn frame
2.7-4.0 s; recolour from a slider to the new frame, median 0.20-0.33 s (kernel round trip
0.03-0.10 s, the rest the browser's frame). Details in ``notebooks/README.md``.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "MeshViewer": "viewer",
    "DescriptorExplorer": "explorer",
    "CorrespondenceView": "correspondence_view",
    "LinkedViews": "linked",
    "link_cameras": "linked",
    "ScreenshotButton": "screenshot",
    "MorphStudio": "morph_studio",
    "morph_viewer": "morph_studio",
    "CohortDashboard": "dashboard",
    "CovariationPanel": "covariation_panel",
    "PredictionPanel": "prediction_panel",
    "load_study": "dashboard",
    "ranking_table": "dashboard",
    "spectral_filters": "filters",
    "scalar_to_rgb": "colors",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    if name not in _LAZY:
        raise AttributeError(f"module 'hwks_lab.widgets' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
