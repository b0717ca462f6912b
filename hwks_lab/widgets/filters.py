"""Spectral filters: which eigenvalues a descriptor's parameters weigh (for teaching plots).

Every descriptor here is a filtered sum ``sum_k w_k phi_k(x)^2``; the filter ``w_k`` is what a
parameter changes. :func:`spectral_filters` takes it from the descriptor's own
``spectral_filters(spectrum, at=None)`` method (HKS: ``exp(-lambda_k t)``; WKS and HWKS:
``exp(-(e - log lambda_k)^2 / (2 sigma^2))``); for a plugin that has none (the method
returns None), a probe: the descriptor computed on a spectrum whose k-th "vertex" carries
only the k-th eigenfunction (``phi_k(x_j)^2 = delta_jk``), i.e. its response to each eigenpair.
"""

from __future__ import annotations

import io

import numpy as np

from ..descriptors.base import eigenvalues_at, pick
from ..spectral import Spectrum

#: at most this many curves per plot (a 100-time HKS would be unreadable)
MAX_CURVES = 6


def spectral_filters(descriptor, spectrum, at=None) -> tuple[np.ndarray, dict]:
    """``(evals (K,), {label: weights (K,)})`` for the non-zero eigenvalues of ``spectrum``.

    The filters are the descriptor's own (its ``spectral_filters`` method: heat and
    band-pass weights, shown as they are, at most 1), evaluated
    at ``at`` (an array of eigenvalues) when given, for smooth curves. A plugin without a
    closed form is probed instead, scaled to a largest value of 1 per curve (only its shape
    matters); the probe exists only at the spectrum's own eigenvalues and ignores ``at``.
    """
    evals = eigenvalues_at(spectrum)
    own = getattr(descriptor, "spectral_filters", None)
    curves = own(spectrum, at=at) if callable(own) else None
    if curves:
        return evals, curves
    if at is None:
        return evals, {k: _unit(v) for k, v in _probe(descriptor, spectrum, evals).items()}
    return evals, {}


def _probe(descriptor, spectrum, evals) -> dict:
    K = len(evals)
    probe = Spectrum(evals, np.eye(K), np.ones(K), 0.0, {"probe": True})
    try:
        resp = np.asarray(descriptor.compute(probe), dtype=np.float64)  # (K, d)
    except Exception:
        return {}
    resp = resp.reshape(K, -1)
    return {f"column {j + 1}": np.abs(resp[:, j]) for j in pick(np.arange(resp.shape[1]), MAX_CURVES)}


def _unit(w):
    w = np.nan_to_num(np.asarray(w, dtype=np.float64).reshape(-1), nan=0.0, posinf=0.0)
    m = np.max(np.abs(w)) if w.size else 0.0
    return w / m if m > 0 else w


def filter_figure(evals, curves: dict, title: str = "", size=(4.6, 2.6), dense=None):
    """A matplotlib Figure (no pyplot state) of the filters over the eigenvalues.

    Points: the weight of each eigenpair of the spectrum; lines: ``dense = (lam, curves)``,
    the same filters on a fine grid (where known), else lines through the points.
    """
    from matplotlib.figure import Figure   # here: matplotlib is heavy, for the plot only

    fig = Figure(figsize=size, dpi=90, layout="constrained")
    ax = fig.add_subplot()
    lam, smooth = dense if dense is not None else (None, {})
    for label, w in curves.items():
        if label in smooth:
            line, = ax.plot(lam, smooth[label], lw=1.2, label=label)
            ax.plot(evals, w, ".", ms=4, color=line.get_color())
        else:
            ax.plot(evals, w, marker=".", ms=3, lw=1.2, label=label)
    ax.set_xscale("log")
    ax.set_xlabel("eigenvalue $\\lambda_k$ (log scale)")
    ax.set_ylabel("weight (max 1)")
    ax.set_ylim(-0.03, 1.08)
    ax.set_title(title, fontsize=10)
    if curves:
        ax.legend(fontsize=7, loc="best")
    return fig


def figure_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
