"""What every part of the report shares: the algorithms' order and labels (from the
registry), the envs' order, configuration labels."""

from __future__ import annotations

from ..algorithms import REGISTRY, report_order
from ..evaluation.grids import axis_stds


#: Known algorithms in report order (others follow, sorted), and their display names.
ALGO_ORDER = report_order()  # the registry's: the paper's own method first
ALGO_LABELS = {name: algo.label for name, algo in REGISTRY.items()}
#: The algorithm whose probability of improvement over every other one is reported.
REFERENCE = ALGO_ORDER[0]  # the paper's own method
CURVE_METRIC = "train/episode_discounted_cost"
ENV_ORDER = ("reacher", "pusher")
ALL_CONFIG_COLUMNS = ("mean_magnitude", "std", "std_x", "std_y", "std_z", "gear_scale",
                      "damping_scale")


def algo_label(algo: str) -> str:
    return ALGO_LABELS.get(algo, algo)


def ordered(names, order) -> list[str]:
    names = set(names)
    return [n for n in order if n in names] + sorted(names - set(order))


def config_label(env: str, protocol: str, row) -> str:
    """Short human name of one configuration, e.g. ``m=1, σ=0.5`` or ``gear=0.8, damping=2``."""
    if protocol == "mismatch":
        return f"gear={row['gear_scale']:g}, damping={row['damping_scale']:g}"
    if protocol == "mass_friction":
        return f"mass={row['mass_scale']:g}, friction={row['friction_scale']:g}"
    if "mean_magnitude" in row:
        return f"m={row['mean_magnitude']:g}, σ={row['std']:g}"
    return "σ=[" + ",".join(f"{s:g}" for s in axis_stds(row)) + "]"


# =========================================================================== loading
