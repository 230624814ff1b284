"""The claims' evidence: what a results bundle holds, as the statistics use it (per-seed
score matrices, paired shifts from nominal, attack rises, SPEC §6's reference episodes, the
adversary's end state), and the two tables CLAIMS.md reports without a verdict rule of its
own (the nominal reference, the sensitivity)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .. import report
from ..bundle import CALIBRATION, checked_table, read_runs, run_dir
from ..calibration import SB3_DDPG, SB3_SEEDS
from ..envs import task_spec
from ..errors import ConfigError
from ..evaluation import protocol_grid
from ..sb3_reference import CSV as SB3_HERE_CSV, ONE_SEED, compare_reference, \
    read_reference, reference_table
from .rule import CONTRADICTED, FLAT_TOL, HOLDS
from .statistics import Bootstrap, Stat, grid_mean, worst_cell

#: a grid that moves every algorithm's cost by less than this share of its nominal cost's
#: std over seeds is said (not judged) to measure the seeds' spread, not the grid's effect
SPREAD_SHARE = 0.1
#: training phase read for the adversary's end state: the last fifth of logged steps
FINAL_PHASE = 0.2
#: SPEC §6: SB3 DDPG at the paper's settings after 50k steps, nominal env: mean, std, seeds
SB3_DDPG_50K = {env: (*by_budget[50_000], SB3_SEEDS) for env, by_budget in SB3_DDPG.items()}


class Evidence:
    """Score matrices of a study: per-seed mean costs ``[seeds, configurations]``."""

    def __init__(self, study: report.Study, boot: Bootstrap, bundle: Path | None = None):
        self.study, self.boot, self.bundle = study, boot, bundle
        self._episodes: dict[tuple[str, str], pd.DataFrame] = {}
        self._cache: dict[tuple, np.ndarray] = {}  # matrices and shifts: pure in their keys

    def has(self, env: str, protocol: str, algo: str) -> bool:
        t = self.study.tables.get((env, protocol))
        return t is not None and (t["algo"] == algo).any()

    def matrix(self, env: str, protocol: str, algo: str) -> np.ndarray:
        key = ("matrix", env, protocol, algo)
        if key not in self._cache:
            self._cache[key] = report.score_matrix(self.study, env, protocol, algo)
            self._cache[key].flags.writeable = False  # shared between statements
        return self._cache[key]

    def attack_bounds(self, env: str, algo: str, complete: bool = True) -> list[float]:
        """The bounds (env, algo) was attacked at: by every one of its attacked seeds
        (``complete``; a bound some seed lacks would put a hole in ``attack_rise``'s
        per-seed matrix), or by any."""
        a = self.study.attack
        a = a[(a["env"] == env) & (a["algo"] == algo)]
        seeds = a.groupby("bound")["seed"].nunique()
        return sorted(float(b) for b, n in seeds.items()
                      if not complete or n == a["seed"].nunique())

    def has_worst(self, env: str, algo: str) -> bool:
        """The runs of (env, algo) carry the attack protocol's worst case (every bound)."""
        a = self.study.attack
        a = a[(a["env"] == env) & (a["algo"] == algo)]
        return bool(len(a)) and (a.groupby(["seed", "bound"])["condition"]
                                 .apply(lambda c: (c == "worst").any()).all())

    def attack_rise(self, env: str, algo: str, bounds: Sequence[float],
                    condition: str = "attacker") -> np.ndarray:
        """Per-seed rise under ``condition`` (the trained attacker, ``worst``, a family
        member) ``[seeds, bounds]`` (seed order)."""
        a = self.study.attack
        a = a[(a["env"] == env) & (a["algo"] == algo) & (a["condition"] == condition)
              & a["bound"].isin(list(bounds))]
        m = a.pivot_table(index="seed", columns="bound", values="rise")
        return m[list(bounds)].to_numpy(np.float64)

    @staticmethod
    def nominal_cell(env: str) -> int:
        """The mismatch grid's gear = damping = 1 cell: no force, nominal physics."""
        grid = pd.DataFrame(protocol_grid(env, "mismatch"))
        return int(np.flatnonzero((grid["gear_scale"] == 1) & (grid["damping_scale"] == 1))[0])

    def nominal(self, env: str, algo: str) -> np.ndarray:
        """Per-seed nominal cost (mean over the nominal cell's episodes)."""
        return self.matrix(env, "mismatch", algo)[:, self.nominal_cell(env)]

    def calibration(self, env: str, algo: str) -> np.ndarray | None:
        """Per-seed mean cost ``[seeds, 1]`` on SPEC §6's reference episodes (the bundle's
        ``calibration_episodes.parquet``, seed order), or ``None`` unless every seed has it."""
        if self.bundle is None:
            return None
        runs = self.study.runs
        seeds = sorted(runs.loc[(runs["env"] == env) & (runs["algo"] == algo), "seed"])
        paths = [run_dir(self.bundle, env, algo, int(x)) / CALIBRATION for x in seeds]
        if not paths or not all(p.exists() for p in paths):
            return None
        return np.array([[checked_table(p, env)["discounted_cost"].mean()] for p in paths])

    def episodes(self, env: str, protocol: str, algo: str) -> pd.DataFrame:
        key = (env, protocol)
        if key not in self._episodes:
            self._episodes[key] = self.study.episodes(env, protocol)
        e = self._episodes[key]
        return e[e["algo"] == algo] if len(e) else e

    def shifts(self, env: str, protocol: str, algo: str) -> np.ndarray:
        """Per-seed mean change of cost from nominal ``[seeds, configurations]``, paired by
        episode: each configuration's episodes minus the nominal cell's episodes of the same
        reset seed (so only the episodes both evaluated count)."""
        key = ("shifts", env, protocol, algo)
        if key not in self._cache:
            self._cache[key] = self._shifts(env, protocol, algo)
            self._cache[key].flags.writeable = False
        return self._cache[key]

    def _shifts(self, env: str, protocol: str, algo: str) -> np.ndarray:
        ep = self.episodes(env, protocol, algo)
        nom = self.episodes(env, "mismatch", algo)
        seeds = sorted(self.study.tables[(env, protocol)].query("algo == @algo")["seed"].unique())
        if len(nom):
            nom = nom.loc[nom["config"] == self.nominal_cell(env),
                          ["seed", "reset_seed", "discounted_cost"]]
        pairs = (ep.merge(nom, on=["seed", "reset_seed"], suffixes=("", "_nominal"))
                 if len(ep) and len(nom) else pd.DataFrame(columns=["seed"]))
        lacking = sorted(int(x) for x in set(seeds) - set(pairs["seed"]))
        if lacking:
            raise ConfigError(f"{self.study.source or self.study.tracking_uri} lacks the "
                              f"per-episode costs of {env} {protocol} or of its nominal "
                              f"mismatch cell for {report.algo_label(algo)} seeds {lacking}: "
                              "the sensitivity pairs episodes by reset seed")
        pairs["shift"] = pairs["discounted_cost"] - pairs["discounted_cost_nominal"]
        m = pairs.pivot_table(index="seed", columns="config", values="shift", aggfunc="mean")
        return m.loc[seeds].to_numpy(np.float64)

    def grid_move(self, env: str, protocol: str, algo: str) -> float:
        """Max − min over configurations of the across-seed mean cost."""
        return float(np.ptp(self.matrix(env, protocol, algo).mean(axis=0)))

    def flatness(self, env: str, protocol: str) -> tuple[float, str | None]:
        """Largest move of any algorithm's across-seed mean cost over the grid, and the
        sentence saying the protocol separates nothing (``None`` when it does)."""
        algos = self.study.algos(env)
        ranges = {a: self.grid_move(env, protocol, a) for a in algos if self.has(env, protocol, a)}
        if not ranges:
            return np.nan, None
        top = max(ranges.values())
        if top >= FLAT_TOL:
            return top, None
        n = self.matrix(env, protocol, algos[0]).shape[1]
        return top, (f"{env} {protocol}: across all {n} configurations no algorithm's mean "
                     f"cost moves by more than {top:.2g} (< {FLAT_TOL:g}; "
                     + ", ".join(f"{report.algo_label(a)} {r:.2g}" for a, r in ranges.items())
                     + "): this protocol cannot separate robustness, so no verdict is read "
                     "into it")

    def scale(self, env: str, protocol: str) -> str | None:
        """How far the grid moves each algorithm's across-seed mean cost, next to its nominal
        cost and that cost's spread over seeds: whether a difference between algorithms is
        one of robustness or of nominal performance."""
        parts, small = [], []
        for a in self.study.algos(env):
            if self.has(env, protocol, a) and self.has(env, "mismatch", a):
                move = self.grid_move(env, protocol, a)
                nom = self.nominal(env, a)
                spread = f" ± {nom.std(ddof=1):.2g} over seeds" if len(nom) > 1 else ""
                parts.append(f"{report.algo_label(a)} {move:.3g} ({100 * move / abs(nom.mean()):.2g} "
                             f"% of its nominal cost {nom.mean():.3g}{spread})")
                small.append(len(nom) > 1 and move < SPREAD_SHARE * nom.std(ddof=1))
        if not parts:
            return None
        note = (f"the {env} {protocol} grid moves the across-seed mean cost by (max − min over "
                "configurations): " + ", ".join(parts))
        if all(small):  # a verdict here still stands; the reader should know what it is about
            note += (f". Every move is under {SPREAD_SHARE:g} of that algorithm's nominal "
                     "cost's std over seeds, so this grid's error bars and differences of "
                     "means are differences between the seeds' nominal performance, not "
                     "sensitivity to the grid")
        return note


def adversary_end_state(bundle: Path, env: str, algo: str) -> pd.DataFrame | None:
    """Per seed, the adversary's mean saturation and mean force norm (as a fraction of the
    largest possible norm) over the last ``FINAL_PHASE`` of its logged training steps."""
    spec = task_spec(env)
    largest = spec.force_bound * np.sqrt(spec.force_dim)
    rows = []
    for r in read_runs(bundle):
        if (r["env"], r["algo"]) != (env, algo):
            continue
        m = checked_table(run_dir(bundle, env, algo, r["seed"]) / "metrics.parquet", env)
        row = {"seed": r["seed"]}
        for key, col, scale in (("train/adversary_saturation", "saturation", 1.0),
                                ("train/adversary_norm", "norm", largest)):
            h = m[m["key"] == key]
            if h.empty:
                return None
            last = h["step"].max()
            h = h[h["step"] >= (1 - FINAL_PHASE) * last]
            row[col] = float(h["value"].mean()) / scale
        rows.append(row)
    return pd.DataFrame(rows) if rows else None


@dataclass
class Reference:
    """Our DDPG's nominal cost against SB3 DDPG's (SPEC §6)."""
    mean: float  # SB3's mean over its seeds
    std: float  # ... and std
    seeds: int  # ... and how many
    ours: Stat  # our mean over seeds, on ``on``
    on: str  # which episodes ours is measured on
    diff: Stat  # ours − SB3's, its CI widened by SB3's own 95 % half-width
    verdict: str  # HOLDS or CONTRADICTED
    relation: str  # higher (worse) | lower (better) | within seed noise


@dataclass
class SameBudget:
    """Our DDPG's (TD3's) cost against SB3's, trained here with each bundled run's own
    settings and seed number (the bundle's ``sb3_reference.csv``, issue 31), both on SPEC §6's
    reference episodes: the numbers of ``sb3_reference.md``."""
    seeds: int
    ours: tuple[float, float]  # mean and std over seeds
    sb3: tuple[float, float]  # ... SB3's
    diff: Stat | None  # ours − SB3's, 95 % Welch interval; None for one seed
    verdict: str  # HOLDS or CONTRADICTED ("" for one seed)
    relation: str  # higher (worse) | lower (better) | within seed noise


def same_budget(ev: Evidence) -> dict[tuple[str, str], SameBudget]:
    """(env, algo) → :class:`SameBudget`, for what the bundle's SB3 reference covers.

    One-sided like the SPEC §6 check (lower, better, holds too), though here the budgets are
    equal: the question is whether our implementation is broken, not whether it is better."""
    sb3 = None if ev.bundle is None else read_reference(Path(ev.bundle) / SB3_HERE_CSV)
    if sb3 is None or not len(sb3):
        return {}  # no reference trained (or a header alone: an interrupted first run)
    out = {}
    for r in compare_reference(reference_table(ev.bundle, sb3)).to_dict("records"):
        diff = (Stat(r["diff"], r["diff_low"], r["diff_high"])
                if not pd.isna(r.get("diff", np.nan)) else None)
        out[r["env"], r["algo"]] = SameBudget(
            int(r["seeds"]), (r["ours_mean"], r["ours_std"]), (r["sb3_mean"], r["sb3_std"]),
            diff, "" if diff is None else CONTRADICTED if diff.low > 0 else HOLDS,
            r.get("relation", "") if diff is not None else ONE_SEED)
    return out


def nominal_rows(ev: Evidence) -> list[dict]:
    """Every algorithm's nominal cost (no force, nominal parameters) with its CI, and for
    DDPG whether it is no worse than SB3 DDPG (SPEC §6) beyond seed noise; for DDPG and TD3
    runs the bundle's own SB3 reference covers, the same against SB3 trained here
    (:func:`same_budget`, key ``same_budget``).

    One-sided because the budgets differ: the reference is SB3 after 50k steps, the study
    trains longer, and more training may lower the cost; only a cost higher than the
    reference's by more than the two seed noises says our DDPG is broken."""
    rows = []
    here = same_budget(ev)
    for env in ev.study.envs:
        for algo in ev.study.algos(env):
            if not ev.has(env, "mismatch", algo):
                continue
            nom = ev.nominal(env, algo)[:, None]
            s = ev.boot.one(grid_mean, nom, "nominal", env, algo)
            row = {"env": env, "algo": algo, "seeds": len(nom), "stat": s,
                   "std": float(nom.std(ddof=1)) if len(nom) > 1 else np.nan}
            if algo == "ddpg" and env in SB3_DDPG_50K:
                mean, std, n = SB3_DDPG_50K[env]
                half = 1.96 * std / np.sqrt(n)  # the reference's own 95 % interval
                same = ev.calibration(env, algo)  # SB3's own episodes, when the bundle has them
                r = s if same is None else ev.boot.one(grid_mean, same, "calibration", env, algo)
                d = Stat(r.value - mean, r.low - mean - half, r.high - mean + half)
                relation = ("higher (worse)" if d.low > 0 else "lower (better)" if d.high < 0
                            else "within seed noise")
                on = ("SB3's episodes" if same is not None
                      else "the nominal cell's episodes, not SB3's")
                row["reference"] = Reference(mean, std, n, r, on, d,
                                             CONTRADICTED if d.low > 0 else HOLDS, relation)
            if (env, algo) in here:
                row["same_budget"] = here[env, algo]
            rows.append(row)
    return rows


def sensitivity_rows(ev: Evidence) -> list[dict]:
    rows = []
    for env in ev.study.envs:
        for protocol in ev.study.protocols(env):
            top, flat = ev.flatness(env, protocol)
            for algo in ev.study.algos(env):
                if not (ev.has(env, protocol, algo) and ev.has(env, "mismatch", algo)):
                    continue
                m = ev.shifts(env, protocol, algo)
                rows.append({"env": env, "protocol": protocol, "algo": algo,
                             "nominal": float(ev.nominal(env, algo).mean()),
                             "sensitivity": ev.boot.one(grid_mean, m, "sens", env, protocol,
                                                        algo),
                             "worst": ev.boot.one(worst_cell, m, "worst", env, protocol,
                                                  algo),
                             "range": ev.grid_move(env, protocol, algo),
                             "flat": flat is not None})
    return rows
