"""The paper's figures: disturbance bar charts and gear × damping heatmaps (SPEC §4).

Every function takes evaluation tables (``mmddpg_rl.evaluation.evaluate`` frames, or their
across-seed summaries) and returns a matplotlib Figure; nothing here trains or evaluates, so
every figure can be rebuilt from the tables stored in MLflow.
"""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from .evaluation.grids import axis_stds  # noqa: E402

MAX_BAR_WIDTH = 18.0  # inches; the Reacher grid with five algorithms would be ~35

#: Axis names with units, for every configuration column a figure draws.
AXIS_LABELS = {
    "gear_scale": "actuator gear scale (× nominal)",
    "damping_scale": "arm joint damping scale (× nominal)",
    "mass_scale": "body mass scale (× nominal)",
    "friction_scale": "friction scale (× nominal)",
}
#: The x axis of a force grid: what the tick labels' symbols mean, with units.
FORCE_AXIS = {
    "reacher": "constant force per episode: mean magnitude m (N), isotropic std σ (N)",
    "pusher": "constant force per episode, zero mean: per-axis std σ = [x, y, z] (N)",
}

FORCE_LABELS = {
    "reacher": lambda r: f"m={r['mean_magnitude']:g}\nσ={r['std']:g}",
    "pusher": lambda r: f"σ=[{r['std_x']:g},{r['std_y']:g},{r['std_z']:g}]",
}


def disturbance_bars(tables: Mapping[str, pd.DataFrame], env: str, *, title: str | None = None,
                     ylabel: str = "discounted cost", xlabel: str | None = None):
    """Grouped bars: one group per disturbance configuration, one bar per algorithm.

    ``tables`` maps an algorithm label to a frame with the configuration columns,
    ``mean_cost`` and ``std_cost`` (±1 std error bars). ``xlabel``: default, the force
    grid's symbols and units (``FORCE_AXIS``) when it is one of the paper's.
    """
    labels = list(tables)
    first = next(iter(tables.values())).reset_index(drop=True)
    names = [force_label(row) for _, row in first.iterrows()]
    x = np.arange(len(names))
    width = 0.8 / max(len(labels), 1)
    wide = min(max(6, 0.7 * len(names) * max(1, len(labels) / 2)), MAX_BAR_WIDTH)
    fig, ax = plt.subplots(figsize=(wide + 1.2, 4.2))
    for i, label in enumerate(labels):
        t = tables[label].reset_index(drop=True)
        ax.bar(x + (i - (len(labels) - 1) / 2) * width, t["mean_cost"], width,
               yerr=t["std_cost"].fillna(0), capsize=2, label=label)
    ax.set_xticks(x, names, fontsize=7)
    ax.set_ylabel(ylabel)
    xlabel = xlabel or FORCE_AXIS.get(env, "force configuration (N)")
    ax.set_xlabel(xlabel)
    ax.set_title(title or f"{env}: constant force per episode")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.005, 1.0))  # beside, not over
    fig.tight_layout()
    return fig


def force_label(row) -> str:
    """A force configuration's tick label, from its columns (any task)."""
    if "mean_magnitude" in row:
        return FORCE_LABELS["reacher"](row)
    return "σ=[" + ",".join(f"{s:g}" for s in axis_stds(row)) + "]"


#: The two model scales of each heatmap protocol: (x: columns, y: rows)
HEATMAP_AXES = {"gear_scale": ("gear_scale", "damping_scale"),
                "mass_scale": ("mass_scale", "friction_scale")}


def _heatmap_axes(table: pd.DataFrame) -> tuple[str, str]:
    # a study's table holds every protocol's columns: another grid's are NaN in these rows
    def has(column: str) -> bool:
        return column in table.columns and bool(table[column].notna().any())

    return HEATMAP_AXES["mass_scale" if has("mass_scale") and not has("gear_scale")
                        else "gear_scale"]


def mismatch_grid(table: pd.DataFrame) -> pd.DataFrame:
    """``mean_cost`` pivoted: rows damping (friction) scale ascending, columns gear (mass)."""
    x, y = _heatmap_axes(table)
    return table.pivot_table(index=y, columns=x, values="mean_cost")


def mismatch_heatmaps(tables: Mapping[str, pd.DataFrame], env: str, *,
                      vmin: float | None = None, vmax: float | None = None):
    """One 5×5 heatmap per algorithm (x gear scale, y damping scale) on a shared colour scale."""
    grids = {k: mismatch_grid(v) for k, v in tables.items()}
    xlabel, ylabel = (AXIS_LABELS.get(c, c.replace("_", " "))
                      for c in _heatmap_axes(next(iter(tables.values()))))
    values = np.concatenate([g.to_numpy().ravel() for g in grids.values()])
    vmin = np.nanmin(values) if vmin is None else vmin
    vmax = np.nanmax(values) if vmax is None else vmax
    n = len(grids)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n + 1, 3.6), squeeze=False)
    im = None
    for ax, (label, grid) in zip(axes[0], grids.items()):
        im = ax.imshow(grid.to_numpy(), origin="lower", cmap="viridis", vmin=vmin, vmax=vmax)
        ax.set_xticks(range(grid.shape[1]), [f"{g:g}" for g in grid.columns])
        ax.set_yticks(range(grid.shape[0]), [f"{d:g}" for d in grid.index])
        ax.set_xlabel(xlabel)
        if ax is axes[0][0]:  # one y label: more would overlap the left neighbour
            ax.set_ylabel(ylabel)
        ax.set_title(f"{env}: {label}", fontsize=9)
        for (i, j), v in np.ndenumerate(grid.to_numpy()):
            ax.text(j, i, f"{v:.1f}", ha="center", va="center", fontsize=6,
                    color="white" if v < (vmin + vmax) / 2 else "black")
    fig.colorbar(im, ax=axes[0].tolist(), label="mean discounted cost", shrink=0.85)
    return fig


def learning_curves(curves: Mapping[str, pd.DataFrame], env: str, *, metric: str):
    """Mean and ±1 std band across seeds of ``metric`` vs env steps, one line per algorithm.

    ``curves`` maps an algorithm label to a frame with columns ``step``, ``mean``, ``std``.
    """
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, c in curves.items():
        ax.plot(c["step"], c["mean"], label=label)
        ax.fill_between(c["step"], c["mean"] - c["std"].fillna(0),
                        c["mean"] + c["std"].fillna(0), alpha=0.2)
    ax.set_xlabel("env steps (training)")
    ax.set_ylabel(metric)
    ax.set_title(env)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def attack_bars(table: pd.DataFrame, env: str, *, group: str = "bound",
                panel: str | None = None, title: str | None = None):
    """Bars of the attack protocol: one group per value of ``group`` (a bound, or an
    algorithm), one bar per condition (nominal / random force / trained attacker), ``mean``
    with ``std`` error bars; with ``panel``, one panel per value of that column (a bound),
    on a shared cost axis, so five algorithms at three bounds stay readable."""
    conditions = ["nominal", "random", "attacker"]
    panels = list(dict.fromkeys(table[panel])) if panel else [None]
    names = list(dict.fromkeys(table[group]))
    x = np.arange(len(names))
    width = 0.8 / len(conditions)
    per_panel = max(4.5, 1.3 * len(names)) if panel is None else max(3.0, 0.9 * len(names))
    fig, axes = plt.subplots(1, len(panels), squeeze=False, sharey=True,
                             figsize=(min(per_panel * len(panels), MAX_BAR_WIDTH) + 1.6, 3.8))
    for ax, value in zip(axes[0], panels):
        sub = table if panel is None else table[table[panel] == value]
        for i, condition in enumerate(conditions):
            t = sub[sub.condition == condition].set_index(group).reindex(names)
            ax.bar(x + (i - 1) * width, t["mean"], width, yerr=t["std"].fillna(0), capsize=2,
                   label={"random": "random force", "attacker": "trained attacker"}.get(
                       condition, condition))
        ax.set_xticks(x, [f"{n:g} N" if isinstance(n, float) else str(n) for n in names])
        ax.set_xlabel("bound (N per force axis)" if group == "bound" else str(group))
        if panel is not None:
            ax.set_title(f"bound {value:g} N per axis" if isinstance(value, float)
                         else str(value), fontsize=10)
    axes[0][0].set_ylabel("discounted cost")
    fig.suptitle(title or f"{env}: trained attacker vs random force")
    axes[0][-1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.005, 1.0))
    fig.tight_layout()
    return fig


def save(fig, path_stem) -> list[str]:
    """Write ``<stem>.png`` and ``<stem>.svg``; returns the paths."""
    paths = [f"{path_stem}.png", f"{path_stem}.svg"]
    fig.savefig(paths[0], dpi=130, bbox_inches="tight")
    # no date and fixed element ids: the same tables give byte-identical SVGs, so a
    # regenerated figure in a results bundle shows in git only when its content changed
    with matplotlib.rc_context({"svg.hashsalt": "mmddpg_rl"}):
        fig.savefig(paths[1], bbox_inches="tight", metadata={"Date": None})
    plt.close(fig)
    return paths
