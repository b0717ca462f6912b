"""Spectral filters: which eigenvalues a descriptor's parameters weigh (for teaching plots).

Every descriptor here is a filtered sum ``sum_k w_k phi_k(x)^2``; the filter ``w_k`` is what a
parameter changes. :func:`spectral_filters` finds it, in this order:

1. the plugin's own ``spectral_filters(spectrum)`` method, if it has one;
2. the grid the plugin resolves on the spectrum (``resolve(spectrum)``): heat times give
   ``exp(-lambda_k t)``, energies give ``exp(-(e - log lambda_k)^2 / (2 sigma^2))``;
3. otherwise a probe: the descriptor computed on a spectrum whose k-th "vertex" carries only
   the k-th eigenfunction (``phi_k(x_j)^2 = delta_jk``), i.e. its response to each eigenpair.
"""

from __future__ import annotations

import numpy as np

#: at most this many curves per plot (a 100-time HKS would be unreadable)
MAX_CURVES = 6


def _pick(values, n=MAX_CURVES):
    values = np.asarray(values).reshape(-1)
    if values.size <= n:
        return list(range(values.size))
    return sorted(set(np.linspace(0, values.size - 1, n).round().astype(int).tolist()))


def spectral_filters(descriptor, spectrum, at=None) -> tuple[np.ndarray, dict]:
    """``(evals (K,), {label: weights (K,)})`` for the non-zero eigenvalues of ``spectrum``.

    Heat and band-pass weights are shown as they are (at most 1); a plugin's own filters and
    the probe are scaled to a largest value of 1 per curve (only their shape matters there).
    ``at`` (an array of eigenvalues) evaluates the filters there instead, for smooth curves;
    the probe (rule 3) exists only at the spectrum's own eigenvalues and ignores it.
    """
    # not spectrum.nonzero(): that copies the (n, K) eigenvectors, 0.8 s at 100k x 300
    evals = np.asarray(spectrum.eigenvalues, dtype=np.float64)
    evals = evals[evals > spectrum.zero_tol]
    own = getattr(descriptor, "spectral_filters", None)
    if callable(own):
        return evals, {k: _unit(v) for k, v in own(spectrum).items()}
    lam = evals if at is None else np.asarray(at, dtype=np.float64)
    resolved = {}
    if callable(getattr(descriptor, "resolve", None)):
        try:
            resolved = dict(descriptor.resolve(spectrum))
        except Exception:  # a plugin whose resolve needs more: use the probe
            resolved = {}
    curves = {}
    if "times" in resolved:
        t = np.asarray(resolved["times"], dtype=np.float64).reshape(-1)
        for i in _pick(t):
            curves[f"t = {t[i]:.3g}"] = np.exp(-lam * t[i])
    sigma = resolved.get("sigma")
    if sigma is not None:
        log_ev = np.log(lam)
        named = {k: v for k, v in resolved.items()
                 if k != "energies" and (k.startswith("e_") or k.startswith("energy"))
                 and np.ndim(v) == 0}
        if named:
            for key, e in named.items():
                curves[f"{key} = {float(e):.3g}"] = np.exp(-(float(e) - log_ev) ** 2 / (2 * sigma**2))
        elif "energies" in resolved:
            es = np.asarray(resolved["energies"], dtype=np.float64).reshape(-1)
            for i in _pick(es):
                curves[f"e = {es[i]:.3g}"] = np.exp(-(es[i] - log_ev) ** 2 / (2 * sigma**2))
    if not curves and at is None:
        return evals, {k: _unit(v) for k, v in _probe(descriptor, spectrum, evals).items()}
    return evals, curves  # heat and band-pass filters peak at 1 (or below) as they are


def _probe(descriptor, spectrum, evals) -> dict:
    from ..spectral import Spectrum

    K = len(evals)
    probe = Spectrum(evals, np.eye(K), np.ones(K), 0.0, {"probe": True})
    try:
        resp = np.asarray(descriptor.compute(probe), dtype=np.float64)  # (K, d)
    except Exception:
        return {}
    resp = resp.reshape(K, -1)
    return {f"column {j + 1}": np.abs(resp[:, j]) for j in _pick(np.arange(resp.shape[1]))}


def _unit(w):
    w = np.nan_to_num(np.asarray(w, dtype=np.float64).reshape(-1), nan=0.0, posinf=0.0)
    m = np.max(np.abs(w)) if w.size else 0.0
    return w / m if m > 0 else w


def filter_figure(evals, curves: dict, title: str = "", size=(4.6, 2.6), dense=None):
    """A matplotlib Figure (no pyplot state) of the filters over the eigenvalues.

    Points: the weight of each eigenpair of the spectrum; lines: ``dense = (lam, curves)``,
    the same filters on a fine grid (where known), else lines through the points.
    """
    from matplotlib.figure import Figure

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
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
