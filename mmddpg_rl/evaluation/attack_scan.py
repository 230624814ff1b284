"""The measured attack bound: the smallest bound of a fixed scan at which the trained
attacker (``judge="attacker"``, the default) or the worst case (``judge="worst"``: the
strongest of the trained attacker's seeds and the task's family, :mod:`.attack_family`)
raises a trained policy's cost by at least ``threshold`` (docs/attack.md).

The scan goes up a documented list of bounds (the task's ``scan_bounds``) and, by default, stops at
the first bound that reaches the threshold: the cost an attacker can inflict grows with its
bound, and each bound costs a full attacker training, so the bounds above it would only
confirm what is already known. The table says which bounds were run.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from dataclasses import dataclass

import pandas as pd

from .. import plots
from ..errors import bad_value
from ..provenance import environment, git_commit
from .attack import AttackSettings, attack, attack_table
from .attack_family import WORST
from .grids import as_task

@dataclass
class ScanResult:
    """``table``: one row per scanned bound with the nominal, random-force, attacker and
    worst-case mean costs, the attacker's std over attacker seeds, the three rises and
    which attacker was the worst case; ``bound``: the first bound whose ``judge`` rise
    (``attacker_rise`` or ``worst_rise``) reaches ``threshold`` (None: none did)."""

    env: str
    threshold: float
    table: pd.DataFrame
    attacks: pd.DataFrame  # attack_table of every bound run: per condition, for figures
    bound: float | None
    judge: str = "attacker"


#: What a scan may judge a bound by: the trained attacker alone, or the worst case
JUDGES = ("attacker", "worst")


def scan_bounds(env: str, user, *, bounds: Sequence[float] | None = None,
                threshold: float = 0.2, settings: AttackSettings | None = None,
                stop_at_first: bool = True, judge: str = "attacker",
                progress: Callable[[str], None] | None = None) -> ScanResult:
    """Attack one trained ``user`` actor at each of ``bounds`` (default: the task's scan bounds)
    in increasing order; see the module docstring."""
    # the scan's bounds: the task's definition (``scan_bounds``; 0.5 … 16 times the
    # training bound where it names none); an unknown task is one line here
    bounds = list(as_task(env).default_scan_bounds if bounds is None else bounds)
    if not bounds or sorted(bounds) != bounds or len(set(bounds)) != len(bounds):
        raise bad_value("bounds", bounds, "a non-empty, strictly increasing list of newtons")
    if not 0 < threshold:
        raise bad_value("threshold", threshold, "a rise > 0 (0.2: +20 %)")
    if judge not in JUDGES:
        raise bad_value("judge", judge, f"one of {list(JUDGES)}")
    results, rows, found = [], [], None
    for bound in bounds:
        result = attack(env, [user], bound=bound, settings=settings)
        results.append(result)
        s = attack_table([result]).set_index("condition")
        rows.append({"bound": bound, "nominal": s.loc["nominal", "mean"],
                     "random": s.loc["random", "mean"], "attacker": s.loc["attacker", "mean"],
                     "attacker_std_seeds": s.loc["attacker", "std_attacker_seeds"],
                     "random_rise": s.loc["random", "rise"],
                     "attacker_rise": s.loc["attacker", "rise"],
                     "worst": s.loc[WORST, "mean"], "worst_rise": s.loc[WORST, "rise"],
                     "worst_of": s.loc[WORST, "worst_of"]})
        if progress is not None:
            progress(f"{env} bound {bound:g} N: attacker rise {rows[-1]['attacker_rise']:+.1%}"
                     f", worst case {rows[-1]['worst_rise']:+.1%} ({rows[-1]['worst_of']})"
                     f", random {rows[-1]['random_rise']:+.1%}")
        if found is None and rows[-1][f"{judge}_rise"] >= threshold:
            found = bound
            if stop_at_first:
                break
    return ScanResult(env, threshold, pd.DataFrame(rows), attack_table(results), found, judge)


def write_scan(result: ScanResult, out: Path, *, source: str, command: str,
               seconds: float, code: tuple[str | None, bool] | None = None) -> list[str]:
    """``<out>/<env>.csv`` (the table), ``<env>.md`` (table, chosen bound, provenance) and
    ``<env>.png/.svg`` (nominal / random / attacker bars per bound); returns the paths.
    ``code``: ``git_commit()`` taken when the scan started (a commit made while it runs is
    not the code it ran); None reads it now."""
    out.mkdir(parents=True, exist_ok=True)
    stem = out / result.env
    result.table.to_csv(f"{stem}.csv", index=False)
    bars = result.attacks.rename(columns={"std_episodes": "std"})
    figures = plots.save(plots.attack_bars(
        bars, result.env, title=f"{result.env}: attack scan on {source}"), stem)
    head, dirty = code if code is not None else git_commit()
    who = ("trained attacker" if result.judge == "attacker" else
           "worst case (the strongest of the trained attacker's seeds and the task's family)")
    chosen = (f"**{result.bound:g} N** per force axis: the first scanned bound at which the "
              f"{who} raises the cost by at least {result.threshold:.0%}."
              if result.bound is not None else
              f"**none**: no scanned bound raised the cost by {result.threshold:.0%} "
              f"(judged on the {who}).")
    cols = ["bound", "nominal", "random", "attacker", "attacker_std_seeds", "worst",
            "random_rise", "attacker_rise", "worst_rise", "worst_of"]
    lines = [f"# Attack scan: {result.env}", "", f"Policy: {source}. Measured bound: {chosen}",
             "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in result.table.iterrows():
        lines.append("| " + " | ".join(
            f"{r[c]:+.1%}" if c.endswith("rise") else f"{r[c]:g}" if c == "bound"
            else str(r[c]) if c == "worst_of" else f"{r[c]:.3f}" for c in cols) + " |")
    versions = ", ".join(f"{k} {v}" for k, v in environment().items())
    lines += ["", "Costs are discounted (γ = 0.99) means over the evaluation episodes (and "
              "attacker seeds); a rise is (mean − nominal) over |nominal|, so a positive one "
              "is a higher cost whatever the cost's sign.", "",
              f"Produced by `{command}` at commit `{head}`{' (local changes)' if dirty else ''}"
              f" in {seconds / 60:.0f} min; {versions}."]
    Path(f"{stem}.md").write_text("\n".join(lines) + "\n")
    return [f"{stem}.csv", f"{stem}.md", *figures]
