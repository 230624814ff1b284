"""The paper's result claims, checked one by one against a results bundle (``CLAIMS.md``).

Every claim is split into *statements* that a statistic can decide ("MMDDPG's mean cost is
lower than DDPG's on the Pusher force grid"). Each statistic is computed over training
seeds and carries a bootstrap CI that resamples seeds **jointly across configurations**
(``report.resample_seeds``), each algorithm's seeds independently of another's. The verdict
rule is fixed here, before any full-study number was seen:

- a comparison "A has a lower cost than B" **holds** when the CI of the difference of means
  (A − B) lies below 0 *and* the CI of P(cost_A < cost_B) lies above ½; it is
  **contradicted** when both lie on the other side; otherwise it is **not resolved** at
  this many seeds;
- a variance comparison "A varies less than B" holds when the CI of the ratio of
  across-seed standard deviations (A / B) lies below 1, is contradicted when it lies above
  1, else is not resolved; other "lower than" statistics (worst cell, spread, sensitivity)
  use the CI of their difference the same way;
- a statement with fewer than ``MIN_SEEDS`` training seeds on either side is **not
  resolved**, whatever its CI: a bootstrap over one or two seeds has (almost) no spread;
- the attack claim (ours, issue 16) compares each seed's *rise* under the attack
  protocol's worst case (its mean cost against the strongest of the trained attacker's
  seeds and the task's state-feedback family ÷ its nominal mean cost − 1, docs/attack.md;
  a bundle attacked before the family existed: under the trained attacker), the attack
  bounds taken as the configurations, by the comparison rule; a bundle without attack
  results leaves it **not evaluated**;
- a claim holds when all its statements hold, is contradicted when any is contradicted, and
  is otherwise not resolved;
- a CI bound is a bootstrap estimate with its own Monte Carlo error (``mc_error``: from the
  replicates' order statistics around the bound). A statement whose verdict would change
  if a deciding bound moved by ``AT_Z`` such errors is marked **at the threshold** instead
  of being decided by the bootstrap's RNG seed; so is a claim whose verdict depends on such
  a statement;
- a protocol whose every algorithm's across-seed mean cost moves less than ``FLAT_TOL``
  over the whole grid cannot separate robustness at all: its claim gets no verdict, and
  CLAIMS.md says so with the number.

Sensitivity (how far a protocol moves a policy's cost from its nominal cost) is *paired*:
each configuration's episode is compared with the nominal episode of the same reset seed
(common random numbers: the first episodes of every configuration and protocol share reset
seeds), so the spread of costs between episodes (Reacher's target position) cancels instead
of showing up as a shift between a 500-episode and a 100-episode mean.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd
from hydra.core.config_store import ConfigStore

from . import report
from .bundle import CALIBRATION, checked_table, load_bundle, read_runs, run_dir
from .bundle_format import versions_of
from .calibration import SB3_DDPG, SB3_SEEDS
from .envs import task_spec
from .errors import ConfigError, bad_value
from .evaluation import CALIBRATION_RESET_SEED, protocol_grid

HOLDS, CONTRADICTED, UNRESOLVED, NO_VERDICT = ("holds", "contradicted", "not resolved",
                                                "no verdict")
AT_THRESHOLD = "at the threshold"
#: a bound this many Monte Carlo standard errors from its threshold or closer does not
#: decide (issue 32: over 30 bootstrap seeds some marks flipped at 2,000 replicates)
AT_Z = 4.0
#: bootstrap replicates: enough that every bound's Monte Carlo error is small next to the
#: CIs (CLAIMS.md prints the largest)
DEFAULT_REPS = 20_000
NOT_EVALUATED = "not evaluated"
#: a grid whose across-seed mean costs move less than this (discounted cost) for every
#: algorithm does not separate anything: "identical to the third decimal"
FLAT_TOL = 1e-3
#: fewer training seeds than this on either side of a statement: not resolved
MIN_SEEDS = 3
#: a grid that moves every algorithm's cost by less than this share of its nominal cost's
#: std over seeds is said (not judged) to measure the seeds' spread, not the grid's effect
SPREAD_SHARE = 0.1
#: training phase read for the adversary's end state: the last fifth of logged steps
FINAL_PHASE = 0.2
#: saturation (fraction of outputs within 1 % of the bound) above which it ran away
RUNAWAY_SATURATION = 0.5
#: mean force norm, as a fraction of its largest possible value, below which it collapsed
COLLAPSE_NORM = 0.01
#: SPEC §6: SB3 DDPG at the paper's settings after 50k steps, nominal env: mean, std, seeds
SB3_DDPG_50K = {env: (*by_budget[50_000], SB3_SEEDS) for env, by_budget in SB3_DDPG.items()}
BASELINES = ("ddpg", "rarl", "pr_ddpg", "nr_ddpg")

QUOTES = {
    "C1": "In the Reacher environment, both MMDDPG and RARL exhibit competitive performance by "
          "achieving low average costs with minimal variance. [...] However, DDPG and "
          "action-robust variants (PR-DDPG and NR-DDPG) show higher sensitivity to "
          "disturbances, as evidenced by their larger error bars.",
    "C2": "As task complexity and the temporal horizon increase, RARL suffers from higher "
          "average costs and significantly larger variances. [...] In contrast, MMDDPG "
          "consistently achieves the lowest average cost and variance in Pusher. [...] "
          "Action-robust methods, such as PR-DDPG and NR-DDPG, perform notably worse, "
          "particularly in the Pusher task.",
    "C3": "Across all parameter configurations, MMDDPG exhibits consistently low costs with a "
          "remarkably smooth performance profile. [...] In contrast, other algorithms—"
          "particularly in the Pusher environment—show pronounced performance fluctuations "
          "as the gear and damping scales vary",
    "C4": "Since the adversary seeks to maximize the cumulative cost, it can increase the "
          "objective arbitrarily by enlarging the disturbance magnitude in the absence of "
          "explicit regularization. [...] By penalizing the disturbance magnitude through "
          "$J_2$, the adversary is discouraged from generating extreme perturbations. As a "
          "result, the training process becomes more stable.",
    "A": "(issue 16, not the paper) The paper's claim is robustness against an adversary; "
         "against the worst force attacker the project can find for each frozen policy (a "
         "DDPG attacker trained on it, or a simple state-feedback push, docs/attack.md), "
         "MMDDPG's cost should rise the least.",
    "nominal": "(SPEC §6, not the paper) Our DDPG should land within seed noise of "
               "Stable-Baselines3 DDPG at the paper's settings.",
}


# =========================================================================== statistics
def grid_mean(m):  # [..., seeds, configs] -> [...]
    return m.mean(axis=(-2, -1))


def error_bar(m):
    """Mean over configurations of the across-seed std (ddof=1): the paper's error bars."""
    return m.std(axis=-2, ddof=1).mean(axis=-1)


def worst_cell(m):
    """Mean over seeds of each seed's worst configuration."""
    return m.max(axis=-1).mean(axis=-1)


def cell_spread(m):
    """Mean over seeds of each seed's std across configurations (how uneven the grid is)."""
    return m.std(axis=-1).mean(axis=-1)


@dataclass
class Stat:
    value: float
    low: float
    high: float
    mc_low: float = 0.0  # Monte Carlo standard error of ``low`` (``mc_error``)
    mc_high: float = 0.0  # ... of ``high``

    def text(self, digits: int = 3) -> str:
        f = report.fmt_num
        return f"{f(self.value, digits)} [{f(self.low, digits)}, {f(self.high, digits)}]"

    @property
    def mc(self) -> float:
        """The larger Monte Carlo error of the two bounds (0 for a point without CI)."""
        return float(np.nanmax([self.mc_low, self.mc_high, 0.0]))


def mc_error(samples: np.ndarray, q: float) -> float:
    """Monte Carlo standard error of the ``q``-quantile of ``samples`` (bootstrap
    replicates), distribution-free: half the distance between the order statistics at
    ``B·q ± sqrt(B·q·(1 − q))``, the ranks within which the quantile of another draw of
    ``B`` replicates falls about two times in three. Infinite replicates give ``inf``."""
    s = np.sort(samples[~np.isnan(samples)])
    n = len(s)
    if n < 2:
        return np.nan
    half = np.sqrt(n * q * (1 - q))
    lo = s[int(np.clip(np.floor(n * q - half), 0, n - 1))]
    hi = s[int(np.clip(np.ceil(n * q + half), 0, n - 1))]
    if lo == hi:  # also two equal infinities
        return 0.0
    return float((hi - lo) / 2)


def _ci(samples: np.ndarray, confidence: float, method: str = "inverted_cdf"
        ) -> tuple[float, float, float, float]:
    """``(low, high, mc_low, mc_high)``: the CI's bounds and their Monte Carlo errors.
    ``inverted_cdf`` picks replicate values (no interpolation), so an infinite ratio
    replicate stays one."""
    samples = samples[~np.isnan(samples)]
    if not len(samples):
        return np.nan, np.nan, np.nan, np.nan
    qs = [(1 - confidence) / 2, (1 + confidence) / 2]
    q = np.quantile(samples, qs, method=method)
    return float(q[0]), float(q[1]), mc_error(samples, qs[0]), mc_error(samples, qs[1])


#: replicates drawn at once (memory: a chunk of a 10-seed, 25-cell grid is 40 MB)
CHUNK = 20_000
#: a statement at the threshold is drawn again with this many times the replicates (its
#: bounds' Monte Carlo errors ~3 times smaller) before it is left at the threshold
REFINE = 10


class Bootstrap:
    """Seed bootstrap with one generator per named statistic (``report.named_rng``), drawn in
    chunks of ``CHUNK`` replicates (one chunk: the draws of a single call)."""

    def __init__(self, reps: int, seed: int, confidence: float):
        self.reps, self.seed, self.confidence = reps, seed, confidence

    def more(self, factor: int) -> "Bootstrap":
        return Bootstrap(self.reps * factor, self.seed, self.confidence)

    def _chunks(self):
        return [min(CHUNK, self.reps - start) for start in range(0, self.reps, CHUNK)]

    def _replicates(self, fn: Callable, m: np.ndarray, rng) -> list[np.ndarray]:
        return [fn(report.resample_seeds(m, k, rng)) for k in self._chunks()]

    def one(self, fn: Callable, m: np.ndarray, *names: str) -> Stat:
        boot = self._replicates(fn, m, report.named_rng(self.seed, *names))
        return Stat(float(fn(m)), *_ci(np.concatenate(boot), self.confidence))

    def _pair(self, fn, a, b, names) -> tuple[np.ndarray, np.ndarray]:
        ra, rb = report.named_rng(self.seed, "a", *names), report.named_rng(self.seed, "b", *names)
        return (np.concatenate(self._replicates(fn, a, ra)),
                np.concatenate(self._replicates(fn, b, rb)))

    def diff(self, fn, a, b, *names) -> Stat:
        ba, bb = self._pair(fn, a, b, names)
        return Stat(float(fn(a) - fn(b)), *_ci(ba - bb, self.confidence))

    def ratio(self, fn, a, b, *names) -> Stat:
        ba, bb = self._pair(fn, a, b, names)
        with np.errstate(divide="ignore", invalid="ignore"):
            boot = ba / bb
            point = float(fn(a) / fn(b)) if fn(b) != 0 else (np.nan if fn(a) == 0 else np.inf)
        return Stat(point, *_ci(boot, self.confidence))

    def improvement(self, a, b, *names) -> Stat:
        rng = report.named_rng(self.seed, "poi", *names)
        parts = [report.improvement_samples(a, b, reps=k, rng=rng) for k in self._chunks()]
        # linear quantiles, as the report's table of P(lower) has them
        samples = np.concatenate([p[1] for p in parts])
        return Stat(parts[0][0], *_ci(samples, self.confidence, method="linear"))


# =========================================================================== verdicts
def possible_below(stat: Stat, threshold: float) -> frozenset[str]:
    """The verdicts of "the CI lies below ``threshold``" (``holds``; above: ``contradicted``;
    else ``not resolved``) that the CI's bounds allow when each may move by ``AT_Z`` of
    its Monte Carlo errors: one verdict when the bootstrap's RNG cannot change it."""
    hi_m, lo_m = AT_Z * np.nan_to_num(stat.mc_high), AT_Z * np.nan_to_num(stat.mc_low)
    out = set()
    if stat.high - hi_m < threshold:
        out.add(HOLDS)
    if stat.low + lo_m > threshold:
        out.add(CONTRADICTED)
    if stat.high + hi_m >= threshold and stat.low - lo_m <= threshold:
        out.add(UNRESOLVED)
    return frozenset(out or {UNRESOLVED})  # NaN bounds: nothing decides


def decided(possible: frozenset[str]) -> str:
    """The one possible verdict, else ``at the threshold``."""
    return next(iter(possible)) if len(possible) == 1 else AT_THRESHOLD


def below(stat: Stat, threshold: float) -> str:
    """``holds`` if the CI lies below ``threshold``, ``contradicted`` if above, ``at the
    threshold`` if the bootstrap's Monte Carlo error could tip it (``possible_below``)."""
    return decided(possible_below(stat, threshold))


def has_enough_seeds(*matrices: np.ndarray) -> bool:
    return min(len(m) for m in matrices) >= MIN_SEEDS


def enough_seeds(verdict: str, *matrices: np.ndarray) -> str:
    """``verdict``, or not resolved when a side has fewer than ``MIN_SEEDS`` seeds."""
    return verdict if has_enough_seeds(*matrices) else UNRESOLVED


def combine(verdicts: Sequence[str]) -> str:
    if not verdicts:
        return UNRESOLVED
    if CONTRADICTED in verdicts:
        return CONTRADICTED
    return HOLDS if all(v == HOLDS for v in verdicts) else UNRESOLVED


def combine_possible(possibles: Sequence[frozenset[str]]) -> frozenset[str]:
    """Every verdict ``combine`` can give when each statement takes any of its possible
    verdicts (all holds -> holds; any contradicted -> contradicted; else not resolved)."""
    if not possibles:
        return frozenset({UNRESOLVED})
    out = set()
    if any(CONTRADICTED in p for p in possibles):
        out.add(CONTRADICTED)
    if not any(p == {CONTRADICTED} for p in possibles):
        if all(HOLDS in p for p in possibles):
            out.add(HOLDS)
        if any(UNRESOLVED in p for p in possibles):
            out.add(UNRESOLVED)
    return frozenset(out)


@dataclass
class Statement:
    text: str
    statistic: str
    stats: list[tuple[str, Stat]]  # (name, value with CI)
    verdict: str
    lean: Optional[str] = None  # see ``lean``: where an unresolved comparison points
    # the verdicts the bounds' Monte Carlo errors allow (``possible_below``); one unless
    # the verdict is at the threshold
    possible: Optional[frozenset] = None

    def __post_init__(self):
        if self.possible is None:
            if self.verdict == AT_THRESHOLD:
                raise ValueError("a statement at the threshold needs its possible verdicts")
            self.possible = frozenset({self.verdict})


@dataclass
class Claim:
    key: str
    title: str
    quote: str
    statements: list[Statement] = field(default_factory=list)
    flat: Optional[str] = None  # why the protocol cannot separate (then no verdict)
    notes: list[str] = field(default_factory=list)
    seeds: int = 0
    missing: Optional[str] = None  # what data it lacks (then not evaluated)

    @property
    def verdict(self) -> str:
        if self.missing:
            return NOT_EVALUATED
        if self.flat:
            return NO_VERDICT
        v = decided(combine_possible([s.possible for s in self.statements]))
        seeds = f"{self.seeds} seed" + ("" if self.seeds == 1 else "s")
        return f"not resolved at {seeds}" if v == UNRESOLVED else v

    def tally(self) -> str:
        """How many statements hold / are contradicted / are not resolved, and how many of
        the unresolved ones lean (``lean``), for the summary table."""
        n = {v: sum(s.verdict == v for s in self.statements)
             for v in (HOLDS, CONTRADICTED, UNRESOLVED, AT_THRESHOLD)}
        leans = [s.lean.split(":")[0] for s in self.statements if s.lean]
        text = f"{n[HOLDS]} / {n[CONTRADICTED]} / {n[UNRESOLVED]} / {n[AT_THRESHOLD]}"
        return text + "".join(f"; {leans.count(x)} {x}" for x in dict.fromkeys(leans))


# =========================================================================== the data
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

    def attack_bounds(self, env: str, algo: str) -> list[float]:
        a = self.study.attack
        return sorted(a.loc[(a["env"] == env) & (a["algo"] == algo), "bound"].unique())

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
                parts.append(f"{report.algo_label(a)} {move:.3g} ({100 * move / nom.mean():.2g} "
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


def lean(by_difference: str, by_p: str) -> Optional[str]:
    """Which way a comparison that the rule leaves unresolved points, when only one of its
    two CIs is past its threshold; ``None`` when both agree. Descriptive: no verdict uses it
    (it was added after the full study's numbers were seen)."""
    if by_difference == by_p:
        return None
    if UNRESOLVED not in (by_difference, by_p):
        return "the two CIs point opposite ways"
    side, which = ((by_difference, "the difference") if by_p == UNRESOLVED
                   else (by_p, "P(lower)"))
    return f"leans {side}: only the CI of {which} is past its threshold"


AT_THRESHOLD_LEAN = ("lean at the threshold: whether it leans depends on the bootstrap's "
                     "draws (a bound within its Monte Carlo error of its threshold)")


def _lower(boot: Bootstrap, ma, mb, env, protocol, a, b
           ) -> tuple[Stat, Stat, frozenset, Optional[str]]:
    """The comparison rule on score matrices: difference of means, P(lower), the possible
    verdicts (both CIs must agree), lean."""
    d = boot.diff(grid_mean, ma, mb, "mean", env, protocol, a, b)
    p = boot.improvement(ma, mb, env, protocol, a, b)
    pa = possible_below(d, 0.0)
    pp = possible_below(Stat(-p.value, -p.high, -p.low, p.mc_high, p.mc_low), -0.5)  # P > ½
    if not has_enough_seeds(ma, mb):  # too few seeds: no verdict and no lean
        return d, p, frozenset({UNRESOLVED}), None
    verdicts = frozenset(va if va == vp else UNRESOLVED for va in pa for vp in pp)
    leans = {lean(va, vp) for va in pa for vp in pp}
    if len(verdicts) > 1 or len(leans) > 1:
        return d, p, verdicts, (AT_THRESHOLD_LEAN if len(leans) > 1 and len(verdicts) == 1
                                else None)
    return d, p, verdicts, leans.pop()


def _settle(ev: Evidence, compute: Callable) -> tuple:
    """``compute(boot)`` (a tuple ending in the possible verdicts and the lean) with the
    study's bootstrap, and again with ``REFINE`` times its replicates when the first is at
    the threshold: more draws decide every statement whose bound is not really at it."""
    out = compute(ev.boot)
    if len(out[-2]) > 1 or out[-1] == AT_THRESHOLD_LEAN:
        out = compute(ev.boot.more(REFINE))
    return out


def lower_cost(ev: Evidence, env, protocol, a, b) -> Statement:
    """A's mean cost over the grid is lower than B's (difference of means and P(better))."""
    d, p, possible, leaning = _settle(ev, lambda boot: _lower(
        boot, ev.matrix(env, protocol, a), ev.matrix(env, protocol, b), env, protocol, a, b))
    la, lb = report.algo_label(a), report.algo_label(b)
    return Statement(f"{la} has a lower mean cost than {lb} ({env}, {protocol})",
                     "difference of grid means; P(cost lower)",
                     [(f"mean {la} − mean {lb}", d), (f"P({la} < {lb})", p)],
                     decided(possible), leaning, possible)


def smaller(ev: Evidence, fn, what: str, env, protocol, a, b, *, ratio=False,
            paired=False) -> Statement:
    """A's ``fn`` statistic is smaller than B's (CI of the ratio vs 1, or difference vs 0);
    ``paired``: of the episode-paired shifts from nominal instead of the costs."""
    get = ev.shifts if paired else ev.matrix
    ma, mb = get(env, protocol, a), get(env, protocol, b)
    la, lb = report.algo_label(a), report.algo_label(b)
    name = f"{what} {la} / {lb}" if ratio else f"{what} {la} − {lb}"

    def compute(boot):
        if ratio:
            s = boot.ratio(fn, ma, mb, what, env, protocol, a, b)
            return s, possible_below(s, 1.0), None
        s = boot.diff(fn, ma, mb, what, env, protocol, a, b)
        return s, possible_below(s, 0.0), None

    s, possible, _ = _settle(ev, compute)
    if not has_enough_seeds(ma, mb):
        possible = frozenset({UNRESOLVED})
    return Statement(f"{la} has a smaller {what} than {lb} ({env}, {protocol})",
                     ("ratio" if ratio else "difference") + f" of {what}", [(name, s)],
                     decided(possible), possible=possible)


# =========================================================================== the claims
def _ordered_union(pairs) -> list[str]:
    return list(dict.fromkeys(x for p in pairs for x in p))


def _seeds(ev: Evidence, env: str, protocol: str, algos) -> int:
    return min((ev.matrix(env, protocol, a).shape[0] for a in algos), default=0)


def _claim(ev: Evidence, key: str, title: str, pairs, env: str, protocol: str,
           statements: Callable) -> Claim:
    """A claim made of ``statements(a, b)`` for each pair whose algorithms are bundled."""
    claim = Claim(key, title, QUOTES[key.split()[0]])
    _, claim.flat = ev.flatness(env, protocol)
    if not claim.flat and (scale := ev.scale(env, protocol)):
        claim.notes.append(scale)
    wanted = _ordered_union(pairs)
    missing = [x for x in wanted if not ev.has(env, protocol, x)]
    if missing:
        claim.notes.append(f"not in the bundle for {env} {protocol}: "
                           + ", ".join(map(report.algo_label, missing)))
    for a, b in pairs:
        if a not in missing and b not in missing:
            claim.statements += statements(a, b)
    claim.seeds = _seeds(ev, env, protocol, [x for x in wanted if x not in missing])
    if not claim.statements:
        claim.notes.append("nothing to compare")
    return claim


def claim_c1(ev: Evidence) -> Claim:
    env, protocol = "reacher", "disturbance"
    pairs = [(a, b) for a in ("mmddpg", "rarl") for b in ("ddpg", "pr_ddpg", "nr_ddpg")]
    return _claim(ev, "C1", "Reacher, force grid: MMDDPG and RARL low cost and small variance; "
                  "DDPG, PR-DDPG, NR-DDPG more sensitive", pairs, env, protocol,
                  lambda a, b: [lower_cost(ev, env, protocol, a, b),
                                smaller(ev, error_bar, "error bar", env, protocol, a, b,
                                        ratio=True),
                                smaller(ev, grid_mean, "sensitivity", env, protocol, a, b,
                                        paired=True)])


def claim_c2(ev: Evidence) -> Claim:
    env, protocol = "pusher", "disturbance"
    pairs = [("mmddpg", b) for b in BASELINES]

    def statements(a, b):
        out = [lower_cost(ev, env, protocol, a, b),
               smaller(ev, error_bar, "error bar", env, protocol, a, b, ratio=True)]
        return out

    return _claim(ev, "C2", "Pusher, force grid: MMDDPG lowest cost and variance; RARL higher "
                  "cost, much larger variance; PR-DDPG, NR-DDPG notably worse", pairs, env,
                  protocol, statements)


def claim_c3(ev: Evidence) -> list[Claim]:
    out = []
    for env in ("reacher", "pusher"):
        protocol = "mismatch"
        if not ev.has(env, protocol, "mmddpg"):
            continue
        pairs = [("mmddpg", b) for b in BASELINES]
        c = _claim(ev, f"C3 {env}", f"{env}, gear × damping grid: MMDDPG lowest mean, lowest worst "
                   "cell, smallest spread across cells", pairs, env, protocol,
                   lambda a, b, env=env: [
                       lower_cost(ev, env, "mismatch", a, b),
                       smaller(ev, worst_cell, "worst cell", env, "mismatch", a, b),
                       smaller(ev, cell_spread, "spread across cells", env, "mismatch", a, b)])
        out.append(c)
    return out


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


def claim_c4(ev: Evidence, bundle: Path) -> Claim:
    claim = Claim("C4", "the fractional objective keeps the adversary from running away or "
                  "collapsing (MMDDPG vs RARL, adversary force and saturation in training)",
                  QUOTES["C4"])
    ends = {}
    for env in ev.study.envs:
        for algo in ("mmddpg", "rarl"):
            end = adversary_end_state(bundle, env, algo)
            if end is None:
                claim.notes.append(f"{env} {report.algo_label(algo)}: no adversary "
                                   "diagnostics in the bundle")
                continue
            ends[(env, algo)] = end
            sat = end[["saturation"]].to_numpy()
            norm = end[["norm"]].to_numpy()
            s = ev.boot.one(grid_mean, sat, "sat", env, algo)
            n = ev.boot.one(grid_mean, norm, "norm", env, algo)
            label = report.algo_label(algo)
            stats = [(f"{label} final saturation", s), (f"{label} final norm / largest", n)]
            if algo != "mmddpg":  # RARL: shown side by side, judged by nothing
                claim.notes.append(f"{env} {label}: final saturation {s.text()}, final force "
                                   f"norm / largest {n.text()}")
                continue
            enough = has_enough_seeds(sat)
            runaway = possible_below(s, RUNAWAY_SATURATION) if enough else {UNRESOLVED}
            claim.statements.append(Statement(
                f"{label}'s adversary does not run away ({env}): final saturation below "
                f"{RUNAWAY_SATURATION:g}", "mean over seeds, last "
                f"{FINAL_PHASE:.0%} of training", stats[:1],
                decided(frozenset(runaway)), possible=frozenset(runaway)))
            flip = {HOLDS: CONTRADICTED, CONTRADICTED: HOLDS, UNRESOLVED: UNRESOLVED}
            collapse = (frozenset(flip[v] for v in possible_below(n, COLLAPSE_NORM))
                        if has_enough_seeds(norm) else frozenset({UNRESOLVED}))
            claim.statements.append(Statement(
                f"{label}'s adversary does not collapse ({env}): final force norm above "
                f"{COLLAPSE_NORM:g} of its largest value", "mean over seeds, last "
                f"{FINAL_PHASE:.0%} of training", stats[1:], decided(collapse),
                possible=collapse))
            claim.seeds = len(end) if not claim.seeds else min(claim.seeds, len(end))
        if (env, "mmddpg") in ends and (env, "rarl") in ends:
            d = ev.boot.diff(grid_mean, ends[(env, "mmddpg")][["saturation"]].to_numpy(),
                             ends[(env, "rarl")][["saturation"]].to_numpy(), "satdiff", env)
            claim.notes.append(f"{env}: final saturation MMDDPG − RARL {d.text()}")
    return claim


#: What each attack condition a claim can be judged on is called in CLAIMS.md.
ATTACK_UNDER = {"worst": "the worst case (the strongest of the trained attacker and the "
                         "task's state-feedback family)",
                "attacker": "a trained attacker"}


def lower_rise(ev: Evidence, env: str, a: str, b: str, bounds: Sequence[float],
               condition: str = "worst") -> Statement:
    """A's cost rises less than B's under ``condition`` (``worst``: the protocol's worst
    case; ``attacker``: the trained attacker alone), over ``bounds``. Both conditions
    resample the same seeds (one RNG stream), so their verdicts compare pairwise."""
    d, p, possible, leaning = _settle(ev, lambda boot: _lower(
        boot, ev.attack_rise(env, a, bounds, condition),
        ev.attack_rise(env, b, bounds, condition), env, "attack", a, b))
    la, lb = report.algo_label(a), report.algo_label(b)
    at = ", ".join(f"{x:g} N" for x in bounds)
    return Statement(f"{la}'s cost rises less than {lb}'s under {ATTACK_UNDER[condition]} "
                     f"({env}, bounds {at})",
                     "difference of mean rises over the bounds; P(rise lower)",
                     [(f"rise {la} − rise {lb}", d), (f"P({la} < {lb})", p)],
                     decided(possible), leaning, possible)


ATTACK_TITLE = ("worst-case attacker: MMDDPG's cost rises least (rise: the mean cost against "
                "the strongest attacker found ÷ the nominal one − 1)")


def claim_attack(ev: Evidence) -> list[Claim]:
    """Per env, MMDDPG's rise under the trained attacker against every attacked baseline;
    one not-evaluated claim when the bundle holds no attack results."""
    if ev.study.attack.empty:
        return [Claim("A", ATTACK_TITLE, QUOTES["A"],
                      missing="the bundle holds no attack results (a study with "
                      "protocols=[disturbance,mismatch,attack], or recipes/bundle.py attack)")]
    out = []
    for env in ev.study.envs:
        attacked = [x for x in ev.study.algos(env) if ev.attack_bounds(env, x)]
        claim = Claim(f"A {env}", f"{env}, {ATTACK_TITLE}", QUOTES["A"])
        bases = [x for x in attacked if x != "mmddpg"]
        if "mmddpg" not in attacked or not bases:
            has = ", ".join(map(report.algo_label, attacked)) or "none"
            claim.missing = (f"{env}: needs the attack results of MMDDPG and of a baseline "
                             f"(attacked: {has})")
            out.append(claim)
            continue
        worst = all(ev.has_worst(env, x) for x in attacked)
        condition = "worst" if worst else "attacker"
        if not worst:
            claim.notes.append("judged on the trained attacker alone: the bundle's attack "
                               "tables of this env lack the worst case (recipes/worst_case.py "
                               "adds it)")
        seeds = []
        for b in bases:
            bounds = sorted(set(ev.attack_bounds(env, "mmddpg")) & set(ev.attack_bounds(env, b)))
            if not bounds:
                claim.notes.append(f"{report.algo_label(b)}: no bound in common with MMDDPG")
                continue
            claim.statements.append(lower_rise(ev, env, "mmddpg", b, bounds, condition))
            seeds += [ev.attack_rise(env, x, bounds, condition).shape[0]
                      for x in ("mmddpg", b)]
            if worst:  # what the verdict was against the trained attacker alone
                alone = lower_rise(ev, env, "mmddpg", b, bounds, "attacker")
                d, p = alone.stats[0][1], alone.stats[1][1]
                claim.notes.append(
                    f"against the trained attacker alone, MMDDPG vs {report.algo_label(b)}: "
                    f"{alone.verdict}{f' ({alone.lean})' if alone.lean else ''}; "
                    f"rise difference {d.text()}, P(lower) {p.text()}")
        for x in attacked:
            bounds = ev.attack_bounds(env, x)
            parts = ([("worst case", "worst"), ("trained attacker", "attacker")] if worst
                     else [("attacker", "attacker")])  # without a family: as it always was
            for name, cond in parts:
                rise = ev.attack_rise(env, x, bounds, cond).mean(axis=0)
                claim.notes.append(f"{report.algo_label(x)}: mean rise under the {name} "
                                   + ", ".join(f"{100 * r:+.1f} % at {b:g} N"
                                               for b, r in zip(bounds, rise)))
        claim.seeds = min(seeds, default=0)
        if not claim.statements:
            claim.notes.append("nothing to compare")
        out.append(claim)
    return out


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


def nominal_rows(ev: Evidence) -> list[dict]:
    """Every algorithm's nominal cost (no force, nominal parameters) with its CI, and for
    DDPG whether it is no worse than SB3 DDPG (SPEC §6) beyond seed noise.

    One-sided because the budgets differ: the reference is SB3 after 50k steps, the study
    trains longer, and more training may lower the cost; only a cost higher than the
    reference's by more than the two seed noises says our DDPG is broken."""
    rows = []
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


@dataclass
class ClaimsResult:
    bundle: Path
    study: str
    claims: list[Claim]
    sensitivity: list[dict]
    nominal: list[dict]
    boot: Bootstrap


def check_claims(bundle: str | Path, *, reps: int = DEFAULT_REPS, seed: int = 0,
                 confidence: float = 0.95) -> ClaimsResult:
    """Every claim's statements, statistics and verdicts, from ``bundle``."""
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise bad_value("bootstrap_reps", reps, "an integer >= 1")
    if not 0 < confidence < 1:
        raise bad_value("confidence", confidence, "a number in (0, 1)")
    root = Path(bundle)
    return claims_of(load_bundle(root), root, Bootstrap(reps, seed, confidence))


def claims_of(study: report.Study, root: Path, boot: Bootstrap) -> ClaimsResult:
    """``check_claims`` on a study already loaded from the bundle ``root``."""
    ev = Evidence(study, boot, root)
    claims = []
    if ev.has("reacher", "disturbance", "mmddpg"):
        claims.append(claim_c1(ev))
    if ev.has("pusher", "disturbance", "mmddpg"):
        claims.append(claim_c2(ev))
    claims += claim_c3(ev)
    claims.append(claim_c4(ev, root))
    claims += claim_attack(ev)
    return ClaimsResult(root, study.label, claims, sensitivity_rows(ev), nominal_rows(ev),
                        ev.boot)


# =========================================================================== CLAIMS.md
RULE = ("Fixed in `mmddpg_rl/claims.py` before the full study's numbers were seen:\n\n"
        + __doc__[__doc__.index("- a comparison"):].strip().replace("``FLAT_TOL``",
                                                                   f"{FLAT_TOL:g}")
        .replace("``AT_Z``", f"{AT_Z:g}").replace(" (``mc_error``: ", " ("))


LEANING = ("**Leaning** (added after the full study's numbers were seen, so it decides "
           "nothing): a comparison left not resolved because only one of its two CIs, the "
           "difference's or P(lower)'s, is past its threshold is marked *leans holds* or "
           "*leans contradicted* in its table and counted in the summary. It shows where more "
           "seeds may decide; no verdict above or below uses it.")


def _mc_line(res: ClaimsResult) -> str:
    """How large the bootstrap's Monte Carlo errors are, over every statement's bounds."""
    stats = [v for c in res.claims for s in c.statements for _, v in s.stats]
    if not stats:
        return ""
    worst = max(stats, key=lambda v: v.mc)
    width = [v.mc / (v.high - v.low) for v in stats
             if np.isfinite(v.mc) and np.isfinite(v.high - v.low) and v.high > v.low]
    at = sum(s.verdict == AT_THRESHOLD for c in res.claims for s in c.statements)
    return (f"Monte Carlo error of the CI bounds (each bound's standard error over bootstrap "
            f"draws, from the replicates' order statistics around it; column *MC error*): at "
            f"most {worst.mc:.2g}, and at most {100 * max(width, default=0):.2g} % of its "
            f"CI's width. A verdict that a bound moved by {AT_Z:g} such errors would change "
            f"is marked *{AT_THRESHOLD}* ({at} statement{'' if at == 1 else 's'}); no other "
            "mark depends on the bootstrap's seed.")


def _versions_lines(bundle: Path) -> list[str]:
    """What the bundle records of the installs behind its numbers (no invented provenance:
    a run that records none says so)."""
    v = versions_of(bundle)
    lines = ["## Versions", ""]
    for what, runs in v["trained"].items():
        lines.append(f"- trained and evaluated under: {what} ({len(runs)} runs)"
                     if what != "not recorded" else
                     f"- trained and evaluated under: not recorded by the runs ({len(runs)} "
                     "runs; they were exported before runs recorded their versions)")
    for e in v["reevaluated"]:
        ver = ", ".join(f"{k} {x}" for k, x in e["versions"].items())
        lines.append(f"- {e['env']} {' and '.join(e['protocols'])} tables re-evaluated under "
                     f"the lock (requirements/lock.txt): {ver}; commit {e['commit'][:12]} "
                     f"(`{e['command']}`, {len(next(iter(e['changes'].values()))['runs'])} "
                     "runs)")
    return lines + [""]


def markdown(res: ClaimsResult) -> str:
    conf = f"{100 * res.boot.confidence:g}%"
    md = report.md_table
    lines = [f"# The paper's claims, checked: study `{res.study}`", "",
             f"From the results bundle `{res.bundle}` by `python recipes/claims.py "
             f"bundle={res.bundle}` (mmddpg_rl/claims.py). Costs are discounted costs: lower "
             f"is better. Every value has a {conf} bootstrap CI over training seeds "
             f"({res.boot.reps} replicates, seed {res.boot.seed}; seeds resampled jointly "
             "across configurations, each algorithm's independently). Error bar: mean over "
             "configurations of the across-seed std of per-seed mean costs (the paper's "
             "error bars). Sensitivity: the mean change of cost from the nominal cost (no force, "
             "nominal gear and damping), each episode paired with the nominal episode of the "
             "same reset seed, per seed.", "", _mc_line(res), "",
             *_versions_lines(res.bundle), "## Verdict rule", "", RULE, "", LEANING, "",
             "## Summary", ""]
    lines += md(["claim", "what", "verdict",
                 "statements: held / contradicted / not resolved / at the threshold"],
                [[c.key, c.title, f"**{c.verdict}**", c.tally() if c.statements else ""]
                 for c in res.claims]
                + [[f"nominal {r['env']}", "our DDPG's nominal cost no worse than SB3 "
                    "DDPG's (SPEC §6) beyond seed noise", f"**{r['reference'].verdict}**", ""]
                   for r in res.nominal if r.get("reference")])
    for c in res.claims:
        lines += [f"## {c.key}: {c.title}", "", f"> {c.quote}", "",
                  f"Verdict: **{c.verdict}**", ""]
        if c.missing:
            lines += [f"**Not evaluated:** {c.missing}.", ""]
        if c.flat:
            lines += [f"**No verdict:** {c.flat}. The statements below compare costs that "
                      "the grid does not move; they measure nominal performance, not "
                      "robustness.", ""]
        lines += [f"- {n}" for n in c.notes] + ([""] if c.notes else [])
        if c.statements:
            lines += md(["statement", "statistic", f"value [{conf} CI]", "MC error",
                         "verdict"],
                        [[s.text, s.statistic, "; ".join(f"{n} = {v.text()}" for n, v in s.stats),
                          " ; ".join(f"{v.mc:.1g}" for _, v in s.stats),
                          s.verdict + (f" ({s.lean})" if s.lean else "")
                          + (" (" + " or ".join(sorted(s.possible)) + " by the draws)"
                             if s.verdict == AT_THRESHOLD else "")]
                         for s in c.statements])
    lines += ["## Sensitivity per protocol", "",
              "How far each protocol moves each algorithm's cost from its nominal cost, "
              "paired by episode (mean over seeds of the grid's mean shift, and of the worst "
              "configuration's shift; only the episodes whose reset seeds the nominal cell also "
              "played count: its first 100); range: max − min over configurations of the "
              "across-seed mean cost. The last column is the protocol's, not the row's: it "
              f"separates when any algorithm's range reaches {FLAT_TOL:g}.", ""]
    lines += md(["env", "protocol", "algorithm", "nominal", f"mean shift from nominal [{conf} CI]",
                 f"worst configuration's shift [{conf} CI]", "range over grid",
                 "protocol separates?"],
                [[r["env"], r["protocol"], report.algo_label(r["algo"]), report.fmt_num(r["nominal"], 3),
                  r["sensitivity"].text(), r["worst"].text(), f"{r['range']:.3g}",
                  f"no (range < {FLAT_TOL:g})" if r["flat"] else "yes"]
                 for r in res.sensitivity])
    lines += ["## Nominal performance vs SB3 DDPG (SPEC §6)", "", f"> {QUOTES['nominal']}",
              "", "Nominal cost: the mismatch grid's gear = damping = 1 cell (no force). SB3 "
              "DDPG reference: 50k steps, 5 seeds, 50 episodes (SPEC §6); ours: the study's "
              "budget, so the check is one-sided: more training may lower the cost. Our DDPG "
              "is compared on the same episodes as SB3's (nominal, no force, reset seeds "
              f"{CALIBRATION_RESET_SEED} + i: each run's `{CALIBRATION}`, `recipes/bundle.py calibrate`) where "
              "the bundle has them, else on the nominal cell's (other reset seeds; the table "
              "says which). It holds when the CI of our mean minus the reference, widened by "
              "the reference's own 95 % half-width, does not lie above 0 (higher, worse, is "
              "contradicted).", ""]
    rows = []
    for r in res.nominal:
        ref = r.get("reference")
        rows.append([r["env"], report.algo_label(r["algo"]), r["seeds"], r["stat"].text(),
                     report.fmt_num(r["std"], 3),
                     f"{ref.mean} ± {ref.std} (n={ref.seeds}); ours on {ref.on} "
                     f"{ref.ours.text()}; diff {ref.diff.text()}" if ref else "",
                     f"{ref.verdict}: {ref.relation}" if ref else ""])
    lines += md(["env", "algorithm", "seeds", f"nominal cost [{conf} CI]", "std over seeds",
                 "SB3 DDPG 50k", "no worse"], rows)
    return "\n".join(lines)


def write_claims(bundle: str | Path, out: str | Path | None = None, **kwargs) -> Path:
    res = check_claims(bundle, **kwargs)
    path = Path(out) if out is not None else Path(bundle) / "CLAIMS.md"
    path.write_text(markdown(res) + "\n")
    return path


@dataclass
class ClaimsConfig:
    bundle: Optional[str] = None  # the results bundle (required)
    output: Optional[str] = None  # None: <bundle>/CLAIMS.md
    bootstrap_reps: int = DEFAULT_REPS
    bootstrap_seed: int = 0
    confidence: float = 0.95


def register_claims_config() -> None:
    ConfigStore.instance().store(name="claims_schema", node=ClaimsConfig)


__all__ = ["CONTRADICTED", "HOLDS", "NOT_EVALUATED", "ClaimsConfig", "check_claims", "markdown",
           "register_claims_config", "write_claims"]
