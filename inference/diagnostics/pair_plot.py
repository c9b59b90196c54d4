"""Pair plots of a run's jammer posterior: one small figure per jammer tracker.

This module owns :func:`write_pair_plots` and :func:`write_pair_plot`. Each
figure crosses the variables of one tracker only (crossing one jammer's x with
another's y means nothing), from the equal-weight draws of
:func:`~gdbn.inference.diagnostics.to_inference_data`, drawn by
``az.plot_pair`` on ArviZ 0.x and by a matplotlib scatter matrix where ArviZ
has no ``plot_pair`` (1.x moved its plots to ``arviz-plots``). A variable
whose draws are all equal (e.g. a radius prior with one value) is left out:
it has nothing to cross.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from gdbn.inference.diagnostics.export import inference_data_groups
from gdbn.inference.diagnostics.weights import trackers_of
from gdbn.inference.records import RunRecord

__all__ = ["pair_plot_path", "write_pair_plot", "write_pair_plots"]

_NAMES = ("jammer_x", "jammer_y", "power_w", "radius_m")
FIGSIZE_IN = 5.0  # square; about 500 x 500 px at 100 dpi (tight bounding box)
DPI = 100


def pair_plot_path(path: str | os.PathLike[str], jammer: int) -> Path:
    """Return where :func:`write_pair_plots` puts a jammer's plot: ``<stem>_jammer<k><suffix>``."""
    path = Path(path)
    return path.with_name(f"{path.stem}_jammer{jammer}{path.suffix}")


def _varying(draws: dict[str, np.ndarray]) -> list[str]:
    names = [n for n in _NAMES if np.ptp(draws[n]) > 0]
    # Position always shows, even for a collapsed posterior (a single point).
    return names if len(names) >= 2 else ["jammer_x", "jammer_y"]


def _scatter_matrix(draws: dict[str, np.ndarray], names: list[str], title: str):
    """Lower-triangle scatter matrix in plain matplotlib (for ArviZ without plot_pair)."""
    import matplotlib.pyplot as plt

    k = len(names) - 1
    fig, axes = plt.subplots(k, k, figsize=(FIGSIZE_IN, FIGSIZE_IN), squeeze=False)
    for r in range(k):
        for c in range(k):
            ax = axes[r][c]
            if c > r:
                ax.set_axis_off()
                continue
            ax.scatter(draws[names[c]], draws[names[r + 1]], s=3, alpha=0.2, color="tab:blue")
            if r == k - 1:
                ax.set_xlabel(names[c], fontsize=8)
            if c == 0:
                ax.set_ylabel(names[r + 1], fontsize=8)
            ax.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=9)
    return fig


def _figure(draws: dict[str, np.ndarray], title: str, use_arviz: bool | None = None):
    import arviz as az

    names = _varying(draws)
    if use_arviz is None:
        use_arviz = hasattr(az, "plot_pair")
    if not use_arviz:
        return _scatter_matrix(draws, names, title)
    data = az.convert_to_inference_data({n: draws[n][None] for n in names})
    # (No textsize / scatter_kwargs: ArviZ 0.23 passes them to a matplotlib
    # API deprecated in 3.11; the markers are thinned afterwards instead.)
    axes = az.plot_pair(data, var_names=names, kind="scatter", figsize=(FIGSIZE_IN, FIGSIZE_IN))
    for ax in np.asarray(axes).ravel():
        for line in ax.get_lines():
            line.set_alpha(0.2)
            line.set_markersize(2.0)
        for coll in ax.collections:
            coll.set_alpha(0.2)
    fig = np.asarray(axes).ravel()[0].get_figure()
    fig.suptitle(title, fontsize=9)
    return fig


def write_pair_plot(
    run: RunRecord | str | os.PathLike[str],
    path: str | os.PathLike[str],
    jammer: int = 0,
    *,
    seed: int = 0,
) -> Path:
    """Write the pair plot of one jammer tracker's posterior to ``path`` (PNG).

    Parameters
    ----------
    run : RunRecord or path to a run record
    path : path
    jammer : int
        Index among the record's trackers.
    seed : int
        Seed of the equal-weight resampling (as :func:`to_inference_data`).
    """
    return write_pair_plots(run, path, seed=seed, jammers=[jammer], exact_path=True)[0]


def write_pair_plots(
    run: RunRecord | str | os.PathLike[str],
    path: str | os.PathLike[str],
    *,
    seed: int = 0,
    jammers: list[int] | None = None,
    exact_path: bool = False,
) -> list[Path]:
    """Write one small pair plot per jammer tracker.

    Parameters
    ----------
    run : RunRecord or path to a run record
    path : path
        Name template: jammer k goes to :func:`pair_plot_path` ``(path, k)``.
    seed : int
        Seed of the equal-weight resampling.
    jammers : list of int, optional
        Trackers to plot (all by default).
    exact_path : bool
        Write the single requested jammer to ``path`` itself.

    Returns
    -------
    list of Path
        The files written, in tracker order.
    """
    import matplotlib

    matplotlib.use("Agg")
    from gdbn.inference.plots import save_figure

    groups, _, _ = inference_data_groups(trackers_of(run), seed)
    post = groups["posterior"]
    n_jam = post["jammer_x"].shape[-1]
    jammers = list(range(n_jam)) if jammers is None else jammers
    for j in jammers:
        if isinstance(j, bool) or not isinstance(j, int) or not 0 <= j < n_jam:
            raise ValueError(f"jammer: expected a tracker index in [0, {n_jam}), got {j!r}")
    out: list[Path] = []
    try:
        for j in jammers:
            draws = {n: post[n][0, :, j] for n in _NAMES}
            fig = _figure(draws, f"jammer tracker {j}: posterior (equal-weight draws)")
            target = Path(path) if exact_path else pair_plot_path(path, j)
            out.append(save_figure(fig, target, dpi=DPI, bbox_inches="tight"))
    except BaseException:
        for written in out:  # all plots or none: no half-written set is left
            written.unlink(missing_ok=True)
        raise
    return out
