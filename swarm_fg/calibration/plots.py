"""Figures for the calibration tools (matplotlib, Agg backend, imported lazily)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..core.atomic import save_figure
from .noise import NoiseCharacterisation
from .range_fit import PowerLawFit

__all__ = ["plot_range_fit", "plot_noise_histogram"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_path(path: str | os.PathLike[str]) -> Path:
    """The file a figure saved as ``path`` ends up in: matplotlib takes the format from the
    suffix and, without one, writes PNG to ``path`` + ``.png`` (a trailing dot dropped)."""
    text = os.fspath(path)
    if not os.path.splitext(text)[1][1:]:
        text = text.rstrip(".") + ".png"
    return Path(text)


def _save(fig, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` to :func:`figure_path` of ``path`` and close it; returns that file.
    InputError if it cannot be written."""

    plt = _pyplot()
    try:
        return save_figure(fig, figure_path(path), dpi=120)
    finally:
        plt.close(fig)


def plot_range_fit(
    fit: PowerLawFit,
    distance_m: np.ndarray,
    magnitude: np.ndarray,
    path: str | os.PathLike[str],
    title: str = "Range calibration",
) -> Path:
    """Sweep points (fitted, saturated), the fitted power law, and the range residuals; writes
    ``path`` (``path.png`` without a suffix) and returns the file written."""
    plt = _pyplot()
    d = np.asarray(distance_m, float)
    m = np.asarray(magnitude, float)
    used = (d >= fit.d_min_m) & (d <= fit.d_max_m) & (m > 0)
    fig, (ax, axr) = plt.subplots(2, 1, figsize=(7, 7), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(d[used], m[used], "o", color="tab:blue", label=f"fitted ({used.sum()})")
    ax.plot(d[~used], m[~used], "x", color="tab:red", label=f"excluded ({(~used).sum()}, saturated)")
    dd = np.linspace(max(d.min(), 1e-3), d.max(), 300)
    ax.plot(
        dd,
        fit.magnitude(dd),
        "-",
        color="k",
        label=f"m = {fit.a:.4g} d^{fit.b:.3f}  (d in m)\n= {fit.a_cm:.4g} d_cm^{fit.b:.3f}",
    )
    if fit.saturation.plateau_level is not None:
        ax.axhline(fit.saturation.plateau_level, color="tab:red", ls=":", lw=1, label="saturation level")
    ax.axvspan(fit.d_min_m, fit.d_max_m, color="tab:green", alpha=0.08, label="valid range")
    ax.set_ylim(0.0, 1.15 * float(m.max()))
    ax.set_ylabel("magnitude")
    ax.set_title(title)
    ax.legend(fontsize=8)
    rng = fit.range_m(m[used])
    axr.plot(d[used], (rng - d[used]) * 100.0, "o", color="tab:blue", ms=4)
    axr.axhline(0.0, color="k", lw=1)
    axr.set_xlabel("distance (m)")
    axr.set_ylabel("range error (cm)")
    fig.tight_layout()
    return _save(fig, path)


def plot_noise_histogram(
    nc: NoiseCharacterisation, ranges_m: np.ndarray, path: str | os.PathLike[str], title: str = "Range noise"
) -> Path:
    """The paper's Fig. 4: range histogram, true distance (red), Gaussian of the same mean and
    variance (blue), and the robust (outlier-free) Gaussian (green, dashed); writes ``path``
    (``path.png`` without a suffix) and returns the file written."""
    from scipy.stats import norm

    plt = _pyplot()
    r = np.asarray(ranges_m, float)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    bins = max(10, min(60, int(np.sqrt(r.size) * 2)))
    ax.hist(r, bins=bins, density=True, color="0.75", edgecolor="0.4", label=f"measured ({r.size})")
    x = np.linspace(r.min() - 0.05, r.max() + 0.05, 400)
    ax.plot(
        x,
        norm.pdf(x, nc.mean_range_m, nc.sigma_range_all_m),
        color="tab:blue",
        label=f"Gaussian, same mean/var (sigma {nc.sigma_range_all_m * 100:.1f} cm)",
    )
    ax.plot(
        x,
        norm.pdf(x, nc.range_center_m, nc.sigma_range_robust_m) * (1 - nc.outlier_fraction),
        color="tab:green",
        ls="--",
        label=f"without outliers (sigma {nc.sigma_range_robust_m * 100:.1f} cm, {nc.n_range_outliers} outliers)",
    )
    ax.axvline(nc.true_distance_m, color="tab:red", lw=2, label=f"actual {nc.true_distance_m * 100:.1f} cm")
    ax.set_xlabel("measured distance (m)")
    ax.set_ylabel("density")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
