"""Scalar fields to per-vertex colours and colour-bar markup (NumPy and matplotlib only).

Kept apart from the widget modules so that the colour buffer a viewer sends can be
recomputed and checked without ipywidgets (the widget tests compare against it).
"""

from __future__ import annotations

import numpy as np

from ..render import CMAP

#: colour-map entries sampled per map (the colour buffer is quantized to 8 bits anyway)
LUT_SIZE = 256


def colormap_lut(cmap: str = CMAP, n: int = LUT_SIZE) -> np.ndarray:
    """(n, 3) uint8 lookup table of the matplotlib colour map ``cmap``."""
    import matplotlib   # here: matplotlib is heavy, for the lookup table only

    rgba = matplotlib.colormaps[cmap].resampled(n)(np.linspace(0.0, 1.0, n))  # (n, 4)
    return np.round(rgba[:, :3] * 255).astype(np.uint8)


def value_range(values, vmin=None, vmax=None, percentiles=(1.0, 99.0)) -> tuple[float, float]:
    """The colour range: given limits, else robust percentiles of the finite values.

    Descriptor fields (HKS, HWKS) have a few extreme vertices; percentiles keep them from
    washing the rest of the mesh into one colour.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    finite = v[np.isfinite(v)]
    if finite.size == 0:
        lo, hi = 0.0, 1.0
    else:
        lo, hi = np.percentile(finite, percentiles)
    lo = float(lo if vmin is None else vmin)
    hi = float(hi if vmax is None else vmax)
    if not hi > lo:  # a constant field
        hi = lo + 1.0
    return lo, hi


def scalar_to_rgb(values, vmin: float, vmax: float, cmap: str = CMAP,
                  nan_color=(128, 128, 128)) -> np.ndarray:
    """(n, 3) uint8 colours of ``values`` (n,) through ``cmap`` over ``[vmin, vmax]``."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)  # (n,)
    lut = colormap_lut(cmap)
    t = (v - vmin) / (vmax - vmin)
    idx = np.clip(np.nan_to_num(t, nan=0.0) * (len(lut) - 1) + 0.5, 0, len(lut) - 1)
    rgb = lut[idx.astype(np.int64)]  # (n, 3)
    bad = ~np.isfinite(v)
    if bad.any():
        rgb[bad] = nan_color
    return rgb


def colorbar_html(vmin: float, vmax: float, cmap: str = CMAP, label: str = "",
                  width: int = 320, stops: int = 16) -> str:
    """A horizontal colour bar as HTML (a CSS gradient: no image to render or send)."""
    lut = colormap_lut(cmap, stops)
    grad = ", ".join(f"rgb({r},{g},{b}) {100 * i / (stops - 1):.1f}%"
                     for i, (r, g, b) in enumerate(lut))
    mid = 0.5 * (vmin + vmax)
    return (
        f'<div class="hwks-colorbar" style="width:{width}px;font-size:11px;font-family:sans-serif">'
        f'<div style="text-align:center">{_escape(label)}</div>'
        f'<div style="height:12px;border:1px solid #888;background:linear-gradient(to right, {grad})">'
        f'</div><div style="display:flex;justify-content:space-between">'
        f"<span>{vmin:.4g}</span><span>{mid:.4g}</span><span>{vmax:.4g}</span></div></div>"
    )


def _escape(text: str) -> str:
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))
