"""The report's numbers: mean ± std across seeds per configuration, worst cases, IQM with
seed-bootstrap CIs and the probability of improvement (on costs: lower is better), learning
curves on a common step grid."""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import scipy.stats
from rliable import metrics as rly

from ..errors import bad_value
from ..envs import TASKS
from ..evaluation import across_seeds
from ..evaluation.attack_family import WORST
from .common import ALGO_ORDER, ALL_CONFIG_COLUMNS, ENV_ORDER, REFERENCE, ordered
from .loading import Study


def named_rng(seed: int, *names: str) -> np.random.Generator:
    """A generator that depends on ``seed`` and the names only (not on what else is computed)."""
    key = [zlib.crc32(n.encode()) for n in names]
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def bootstrap_ci(samples: np.ndarray, confidence: float,
                 method: str = "linear") -> tuple[float, float]:
    """The central ``confidence`` interval of bootstrap replicates ``samples``: their
    quantiles at (1 ∓ confidence) / 2, by numpy's quantile ``method`` (``linear``, numpy's
    default, for the report; the claims pick replicate values, ``inverted_cdf``). The one
    CI helper of the project. The levels go through ``np.percentile`` in percent, the way
    the report's published intervals were computed; at every usual confidence (0.95
    included) they are the same floats as ``(1 ∓ confidence) / 2``."""
    lo, hi = np.percentile(samples, [50 * (1 - confidence), 50 * (1 + confidence)],
                           method=method)
    return float(lo), float(hi)


def resample_seeds(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``reps`` bootstrap copies ``[reps, seeds, configs]`` of ``scores [seeds, configs]``.

    Training seeds are drawn with replacement **jointly across configurations**: one draw of
    seed indices per replicate, applied to every column. One seed's policy is evaluated on
    every configuration, so a grid's columns are not independent replicates; resampling them
    separately (rliable's ``StratifiedBootstrap``, made for tasks from separate training runs)
    would treat a 20-configuration grid as 20 independent replicates and shrink every CI.
    """
    n = scores.shape[0]
    idx = rng.integers(0, n, size=(reps, n))
    return scores[idx]


def iqm_interval(costs: np.ndarray, *, reps: int, rng: np.random.Generator,
                 confidence: float = 0.95) -> tuple[float, float, float]:
    """IQM of ``costs [seeds, configs]`` (``rliable.metrics.aggregate_iqm``) and its CI."""
    point = float(rly.aggregate_iqm(costs))
    boot = resample_seeds(costs, reps, rng).reshape(reps, -1)
    # the same 25 % trimmed mean as aggregate_iqm, over every replicate at once
    samples = scipy.stats.trim_mean(boot, proportiontocut=0.25, axis=1)
    return (point, *bootstrap_ci(samples, confidence))


def improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``P(X > Y)`` (ties ½) per task, averaged over tasks, for ``[..., runs, tasks]`` batches.

    Equal to ``rliable.metrics.probability_of_improvement`` (Mann–Whitney U / (n_x n_y)).
    """
    gt = x[..., :, None, :] > y[..., None, :, :]
    eq = x[..., :, None, :] == y[..., None, :, :]
    per_task = (gt + 0.5 * eq).mean(axis=(-3, -2))
    return per_task.mean(axis=-1)


def improvement_interval(costs_x: np.ndarray, costs_y: np.ndarray, *, reps: int,
                         rng: np.random.Generator, confidence: float = 0.95):
    """Probability that X has the lower cost than Y, and its CI.

    ``rliable`` scores are higher-is-better, so it is given the negated costs:
    ``probability_of_improvement(-costs_x, -costs_y) = P(cost_X < cost_Y)``. The bootstrap
    resamples each algorithm's training seeds independently of the other's (separate
    training runs), each jointly across configurations (``resample_seeds``).
    """
    point, samples = improvement_samples(costs_x, costs_y, reps=reps, rng=rng)
    return (point, *bootstrap_ci(samples, confidence))


def improvement_samples(costs_x: np.ndarray, costs_y: np.ndarray, *, reps: int,
                        rng: np.random.Generator) -> tuple[float, np.ndarray]:
    """``P(cost_X < cost_Y)`` and its ``reps`` bootstrap replicates (``improvement_interval``'s
    resampling), for a caller that needs more of them than two quantiles.

    The replicates are ``improvement`` of the resampled matrices (the draws are
    ``resample_seeds``'), computed without building them: a replicate's pairwise comparison
    only counts how often it drew each seed, so its sum is ``counts_x · C · counts_y`` with
    ``C`` the original seeds' comparison (1, ½ for a tie, 0). Those sums are multiples of ½
    far below 2⁵³, exact in any order, so every replicate is the float ``improvement``
    gives, in a fraction of the time and memory (``tests/test_report.py``)."""
    sx, sy = -np.asarray(costs_x, np.float64), -np.asarray(costs_y, np.float64)
    point = float(rly.probability_of_improvement(sx, sy))
    (nx, tasks), ny = sx.shape, sy.shape[0]
    cx = _draw_counts(rng.integers(0, nx, size=(reps, nx)), nx)  # resample_seeds' draws
    cy = _draw_counts(rng.integers(0, ny, size=(reps, ny)), ny)
    pairs = (sx[:, None, :] > sy[None, :, :]) + 0.5 * (sx[:, None, :] == sy[None, :, :])
    sums = ((cx @ pairs.reshape(nx, ny * tasks)).reshape(reps, ny, tasks)
            * cy[:, :, None]).sum(axis=1)
    # the same two means as improvement's: over the seed pairs (the sum divided once by
    # their count), then over the tasks
    return point, (sums / (nx * ny)).mean(axis=-1)


def _draw_counts(draws: np.ndarray, n: int) -> np.ndarray:
    """How often each of ``n`` seeds was drawn in each row of ``draws [reps, n]``, as floats."""
    reps = draws.shape[0]
    flat = (draws + n * np.arange(reps)[:, None]).ravel()
    return np.bincount(flat, minlength=reps * n).reshape(reps, n).astype(np.float64)


def score_matrix(study: Study, env: str, protocol: str, algo: str) -> np.ndarray:
    """Per-seed mean costs ``[seeds, configurations]`` (seed order, grid order)."""
    t = study.tables[(env, protocol)]
    t = t[t["algo"] == algo]
    return t.pivot_table(index="seed", columns="config", values="mean_cost").to_numpy(np.float64)


@dataclass
class Tables:
    """The report's numbers (every cost: lower is better).

    Attributes:
        across_seeds: per (env, protocol, algo, configuration): the configuration columns,
            ``config``, ``config_label``, ``mean_cost`` and ``std_cost`` (mean and std,
            ``ddof=1``, over seeds of the per-seed mean costs) and ``seeds``.
        worst_case: per (env, protocol, algo): ``worst_config_label``,
            ``worst_mean_cost``/``worst_std_cost`` (the configuration with the highest
            across-seed mean, and its across-seed std), ``seed_worst_mean``/``seed_worst_std``
            (mean and std over seeds of each seed's own worst configuration),
            ``grid_mean``/``grid_std`` (over seeds of each seed's mean over the grid), ``seeds``.
        iqm: per (env, protocol, algo): ``iqm``, ``ci_low``, ``ci_high`` over the
            seeds × configurations matrix of per-seed mean costs.
        improvement: per (env, protocol, baseline): ``probability`` that the reference
            (``algo``, MMDDPG) has the lower cost, ``ci_low``, ``ci_high``.
        curves: per (env, algo, step): ``mean``, ``std`` (over seeds), ``seeds``.
        attack: per (env, algo, bound) of the runs attacked (``attack_summary``); empty
            when none was.
        worst: per (env, algo, bound, condition) of the runs whose attack carries the worst
            case (``worst_summary``: the trained attacker, each family member, the worst
            case); empty when none does.
    """

    across_seeds: pd.DataFrame
    worst_case: pd.DataFrame
    iqm: pd.DataFrame
    improvement: pd.DataFrame
    curves: pd.DataFrame
    reps: int
    seed: int
    confidence: float
    attack: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(
        columns=ATTACK_SUMMARY_COLUMNS))
    worst: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(
        columns=WORST_SUMMARY_COLUMNS))

    def tidy(self) -> pd.DataFrame:
        """Every number in one long frame (``results.csv``).

        Columns: ``table``, ``env``, ``protocol``, ``algo``, ``baseline``, ``config``,
        the configuration columns, ``step``, ``statistic``, ``value``, ``ci_low``,
        ``ci_high``, ``seeds``, ``lower_is_better``; with attack rows (table ``attack``,
        protocol ``attack``) also ``bound``, after the configuration columns (a report of
        the paper's two protocols keeps the columns it always had).
        """
        parts = [
            *_long(self.across_seeds.rename(columns={"config_label": "config_name"}),
                   "across_seeds", ["mean_cost", "std_cost"], lower_is_better=True),
            *_long(self.worst_case.rename(columns={"worst_config_label": "config_name"}),
                   "worst_case", ["worst_mean_cost", "worst_std_cost", "seed_worst_mean",
                                  "seed_worst_std", "grid_mean", "grid_std"],
                   lower_is_better=True),
            *_long(self.iqm, "iqm", ["iqm"], lower_is_better=True),
            *_long(self.improvement, "probability_of_improvement", ["probability"],
                   lower_is_better=False),
            *_long(self.curves, "learning_curve", ["mean", "std"], protocol="train",
                   lower_is_better=True),
            *_attack_long(self.attack), *_worst_long(self.worst)]
        return _tidy_columns(pd.concat(parts, ignore_index=True), len(self.attack) > 0)


def _long(frame: pd.DataFrame, table: str, stats, **fixed) -> list[pd.DataFrame]:
    """``frame`` once per statistic of ``stats``, that statistic as ``value``."""
    parts = []
    for stat in stats:
        f = frame.copy()
        f["table"] = table
        f["statistic"] = stat
        f["value"] = frame[stat]
        for k, v in fixed.items():
            f[k] = v
        parts.append(f)
    return parts


def _attack_long(attack: pd.DataFrame) -> list[pd.DataFrame]:
    """The attack summary, long: each statistic's mean over seeds and its std."""
    if not len(attack):
        return []
    parts = []
    base = attack[["env", "algo", "bound", "seeds"]]
    for stat in ATTACK_STATS:
        for name in (stat, f"{stat}_std"):
            f = base.assign(table="attack", protocol="attack", statistic=name,
                            value=attack[name], lower_is_better=True,
                            config_name=[f"{b:g} N" for b in base["bound"]])
            if name == stat:  # the mean over seeds carries its bootstrap CI
                f = f.assign(ci_low=attack[f"{stat}_ci_low"],
                             ci_high=attack[f"{stat}_ci_high"])
            parts.append(f)
    return parts


def _worst_long(w: pd.DataFrame) -> list[pd.DataFrame]:
    """The worst-case summary, long: per attacker its rise (with its CI), the rise's std
    and the cost."""
    if not len(w):
        return []
    return [w[["env", "algo", "bound", "seeds"]].assign(
        table="attack_worst", protocol="attack",
        statistic=[f"{c}_{stat}" for c in w["condition"]], value=w[stat],
        lower_is_better=True, config_name=[f"{b:g} N" for b in w["bound"]],
        **({"ci_low": w["rise_ci_low"], "ci_high": w["rise_ci_high"]} if ci else {}))
        for stat, ci in (("rise", True), ("rise_std", False), ("cost", False))]


def _tidy_columns(out: pd.DataFrame, attacked: bool) -> pd.DataFrame:
    """``results.csv``'s columns in their order, a CI only on a point estimate."""
    cols = ["table", "env", "protocol", "algo", "baseline", "config", "config_name",
            *ALL_CONFIG_COLUMNS, *(["bound"] if attacked else []), "step", "statistic",
            "value", "ci_low", "ci_high", "seeds", "lower_is_better"]
    for col in cols:
        if col not in out:
            out[col] = np.nan
    # a CI belongs to its point estimate only
    point = (out["statistic"].isin(["iqm", "probability"])
             | out["table"].isin(["attack", "attack_worst"]))
    for col in ("ci_low", "ci_high"):
        out.loc[~point, col] = np.nan
    out = out[cols].reset_index(drop=True)
    for col in ("config", "seeds"):
        out[col] = out[col].astype("Int64")
    return out


#: The attack protocol's per-seed statistics: each condition's mean cost, and the rise of
#: the random force and of the trained attacker ((the condition's mean − the nominal mean) ÷ |the nominal mean|).
ATTACK_STATS = ("nominal_cost", "random_cost", "attacker_cost", "random_rise", "attacker_rise")
ATTACK_SUMMARY_COLUMNS = ["env", "algo", "bound", "seeds"] + [
    f"{s}{k}" for s in ATTACK_STATS for k in ("", "_std", "_ci_low", "_ci_high")]


def attack_matrix(study: Study, env: str, algo: str, bound: float) -> np.ndarray:
    """Per-seed ``[seeds, ATTACK_STATS]`` of one (env, algo, bound), seed order."""
    a = study.attack
    g = a[(a["env"] == env) & (a["algo"] == algo) & (a["bound"] == bound)]
    cost = g.pivot_table(index="seed", columns="condition", values="mean")
    rise = g.pivot_table(index="seed", columns="condition", values="rise")
    return np.column_stack([cost["nominal"], cost["random"], cost["attacker"],
                            rise["random"], rise["attacker"]]).astype(np.float64)


def attack_summary(study: Study, *, reps: int, seed: int, confidence: float) -> pd.DataFrame:
    """Per (env, algo, bound) of the attacked runs: the mean over seeds of each
    ``ATTACK_STATS`` entry, its std over seeds (ddof=1) and a seed-bootstrap percentile CI of
    the mean. Seeds are resampled jointly across the five statistics (one draw per
    replicate: one seed's policy played all three conditions)."""
    a = study.attack
    rows = []
    for env in ordered(a["env"].unique(), ENV_ORDER):
        e = a[a["env"] == env]
        for bound in sorted(e["bound"].unique()):  # bound by bound, algorithms side by side
            for algo in ordered(e.loc[e["bound"] == bound, "algo"].unique(), ALGO_ORDER):
                m = attack_matrix(study, env, algo, bound)
                boot = resample_seeds(m, reps, named_rng(seed, "attack", env, algo, f"{bound:g}"))
                boot = boot.mean(axis=1)  # [reps, stats]
                row = {"env": env, "algo": algo, "bound": float(bound), "seeds": len(m)}
                for j, stat in enumerate(ATTACK_STATS):
                    lo, hi = bootstrap_ci(boot[:, j], confidence)
                    row.update({stat: float(m[:, j].mean()),
                                f"{stat}_std": (float(m[:, j].std(ddof=1)) if len(m) > 1
                                                else np.nan),
                                f"{stat}_ci_low": lo, f"{stat}_ci_high": hi})
                rows.append(row)
    return pd.DataFrame(rows, columns=ATTACK_SUMMARY_COLUMNS)


#: ``worst_summary``'s columns: per (env, algo, bound, condition), the mean over seeds of
#: the rise (with std and bootstrap CI) and of the cost, and ``worst_seeds``: of how many
#: seeds this condition was the worst case (the trained attacker: any of its seeds).
WORST_SUMMARY_COLUMNS = ["env", "algo", "bound", "condition", "seeds", "rise", "rise_std",
                         "rise_ci_low", "rise_ci_high", "cost", "worst_seeds"]


def worst_conditions(study: Study, env: str) -> list[str]:
    """The env's attackers in the report's order: the trained attacker, the task's family
    members (the definition's order), the worst case."""
    a = study.attack[study.attack["env"] == env]
    have = set(a["condition"])
    task = TASKS.get(env)
    names = [m.name for m in task.family] if task is not None else sorted(
        have - {"nominal", "random", "attacker", WORST})
    return ["attacker", *[n for n in names if n in have], WORST]


def worst_summary(study: Study, *, reps: int, seed: int, confidence: float) -> pd.DataFrame:
    """Per (env, algo, bound) of the runs whose attack tables carry the worst case, each
    attacker's rise (``worst_conditions``): mean over seeds, std, a seed-bootstrap percentile
    CI (seeds resampled jointly across the attackers: one policy played them all) and how
    many seeds' worst case it is."""
    a = study.attack
    rows = []
    for env in ordered(a["env"].unique(), ENV_ORDER):
        e = a[a["env"] == env]
        if not (e["condition"] == WORST).any():
            continue
        conditions = worst_conditions(study, env)
        for bound in sorted(e["bound"].unique()):
            for algo in ordered(e.loc[e["bound"] == bound, "algo"].unique(), ALGO_ORDER):
                g = e[(e["bound"] == bound) & (e["algo"] == algo)]
                if not (g["condition"] == WORST).any():
                    continue
                rise = g.pivot_table(index="seed", columns="condition", values="rise")
                cost = g.pivot_table(index="seed", columns="condition", values="mean")
                m = rise[conditions].to_numpy(np.float64)
                boot = resample_seeds(m, reps, named_rng(seed, "worst", env, algo, f"{bound:g}"))
                boot = boot.mean(axis=1)
                source = g[g["condition"] == WORST].set_index("seed")["worst_of"]
                source = source.where(~source.str.startswith("attacker_seed"), "attacker")
                for j, c in enumerate(conditions):
                    lo, hi = bootstrap_ci(boot[:, j], confidence)
                    rows.append({"env": env, "algo": algo, "bound": float(bound),
                                 "condition": c, "seeds": len(m), "rise": float(m[:, j].mean()),
                                 "rise_std": (float(m[:, j].std(ddof=1)) if len(m) > 1
                                              else np.nan),
                                 "rise_ci_low": lo, "rise_ci_high": hi,
                                 "cost": float(cost[c].mean()),
                                 "worst_seeds": int(len(m) if c == WORST
                                                    else (source == c).sum())})
    return pd.DataFrame(rows, columns=WORST_SUMMARY_COLUMNS)


def learning_curve(study: Study, env: str, algo: str, *, points: int = 100) -> pd.DataFrame:
    """Mean and std over seeds of the learning curve on a common step grid.

    Steps are binned into ``points`` equal bins over ``(0, last step of env]``; each seed's
    values are averaged within a bin, then mean/std (``ddof=1``) are taken over the seeds
    with a value in that bin. A bin's ``step`` is the mean of the steps that fell in it, so
    fixed-length episodes (every seed ends episodes on the same steps) align exactly when
    ``points`` is at least the number of episodes.
    """
    c = study.curves[study.curves["env"] == env]
    empty = pd.DataFrame(columns=["step", "mean", "std", "seeds"])
    if c.empty:
        return empty
    last = float(c["step"].max())
    c = c[c["algo"] == algo]
    if c.empty:
        return empty
    width = last / points if last > 0 else 1.0
    c = c.assign(bin=np.clip(np.ceil(c["step"] / width) - 1, 0, points - 1).astype(int))
    per_seed = c.groupby(["bin", "seed"]).agg(step=("step", "mean"), value=("value", "mean"))
    per_seed = per_seed.reset_index()
    g = per_seed.groupby("bin")
    out = pd.DataFrame({"step": g["step"].mean(), "mean": g["value"].mean(),
                        "std": g["value"].std(ddof=1), "seeds": g["seed"].nunique()})
    return out.reset_index(drop=True)


def compute_tables(study: Study, *, reps: int = 2000, seed: int = 0, confidence: float = 0.95,
                   curve_points: int = 100, reference: str = REFERENCE) -> Tables:
    """Every table of the report. Bootstrap: ``reps`` replicates, seeded by ``seed``.

    The generator of each (env, protocol, algo[, baseline]) entry depends only on ``seed``
    and those names, so an entry does not change when other algorithms join the study.
    Comparisons that need ``reference`` or a baseline absent from an (env, protocol) are
    skipped.
    """
    _check_settings(reps, seed, confidence, curve_points)
    boot = _Bootstrap(reps, seed, confidence)
    rows = _Rows()
    for env in study.envs:
        for protocol in study.protocols(env):
            _protocol_rows(study, env, protocol, boot, reference, rows)
        rows.curves += _curves(study, env, curve_points)
    return Tables(
        across_seeds=_frame(rows.across, ["env", "protocol", "algo", "config", "config_label",
                                          "mean_cost", "std_cost", "seeds"]),
        worst_case=_frame(rows.worst, ["env", "protocol", "algo", "config",
                                       "worst_config_label", "worst_mean_cost",
                                       "worst_std_cost", "seed_worst_mean", "seed_worst_std",
                                       "grid_mean", "grid_std", "seeds"]),
        iqm=_frame(rows.iqm, ["env", "protocol", "algo", "iqm", "ci_low", "ci_high", "seeds",
                              "configs"]),
        improvement=_frame(rows.improvement, ["env", "protocol", "algo", "baseline",
                                              "probability", "ci_low", "ci_high", "seeds",
                                              "baseline_seeds"]),
        curves=_frame(rows.curves, ["env", "algo", "step", "mean", "std", "seeds"]),
        reps=int(reps), seed=int(seed), confidence=float(confidence),
        attack=attack_summary(study, reps=reps, seed=seed, confidence=confidence),
        worst=worst_summary(study, reps=reps, seed=seed, confidence=confidence))


def _check_settings(reps, seed, confidence, curve_points) -> None:
    if isinstance(reps, bool) or not isinstance(reps, (int, np.integer)) or reps < 1:
        raise bad_value("bootstrap_reps", reps, "an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise bad_value("bootstrap_seed", seed, "an integer >= 0")
    if not 0 < confidence < 1:
        raise bad_value("confidence", confidence, "a number in (0, 1)")
    if isinstance(curve_points, bool) or not isinstance(curve_points, int) or curve_points < 1:
        raise bad_value("curve_points", curve_points, "an integer >= 1")


@dataclass(frozen=True)
class _Bootstrap:
    """The report's bootstrap: ``reps`` replicates, each entry's generator named from
    ``seed`` (``named_rng``), percentile CIs at ``confidence``."""

    reps: int
    seed: int
    confidence: float

    def rng(self, *names: str) -> np.random.Generator:
        return named_rng(self.seed, *names)


@dataclass
class _Rows:
    """The tables' rows as ``compute_tables`` gathers them (frames or dicts, per table)."""

    across: list[pd.DataFrame] = field(default_factory=list)
    worst: list[dict] = field(default_factory=list)
    iqm: list[dict] = field(default_factory=list)
    improvement: list[dict] = field(default_factory=list)
    curves: list[pd.DataFrame] = field(default_factory=list)


def _protocol_rows(study: Study, env: str, protocol: str, boot: _Bootstrap, reference: str,
                   rows: _Rows) -> None:
    """One (env, protocol): per algorithm its across-seed table, worst case and IQM, then
    ``reference`` against each baseline, into ``rows``."""
    t = study.tables[(env, protocol)]
    algos = ordered(t["algo"].unique(), ALGO_ORDER)
    labels = t.drop_duplicates("config").set_index("config")["config_label"]
    matrices = {}
    for algo in algos:
        a = _across(study, env, protocol, algo, labels)
        rows.across.append(a)
        m = score_matrix(study, env, protocol, algo)
        matrices[algo] = m
        rows.worst.append({"env": env, "protocol": protocol, "algo": algo,
                           **_worst_case(a, m)})
        point, lo, hi = iqm_interval(m, reps=boot.reps, confidence=boot.confidence,
                                     rng=boot.rng("iqm", env, protocol, algo))
        rows.iqm.append({"env": env, "protocol": protocol, "algo": algo, "iqm": point,
                         "ci_low": lo, "ci_high": hi, "seeds": len(m), "configs": m.shape[1]})
    if reference in matrices:
        rows.improvement += _improvement_rows(env, protocol, matrices, reference, boot)


def _across(study: Study, env: str, protocol: str, algo: str,
            labels: pd.Series) -> pd.DataFrame:
    """The algorithm's mean ± std across seeds per configuration, with the row's names."""
    a = across_seeds(study.per_seed(env, protocol, algo))
    a.insert(0, "config", np.arange(len(a)))
    a.insert(1, "config_label", labels.loc[a["config"]].to_numpy())
    a.insert(0, "algo", algo)
    a.insert(0, "protocol", protocol)
    a.insert(0, "env", env)
    return a


def _worst_case(a: pd.DataFrame, m: np.ndarray) -> dict:
    """The configuration of highest across-seed mean (``a``), and over the seeds of ``m``
    (``[seeds, configurations]``) each seed's worst configuration and grid mean."""
    w = a.loc[a["mean_cost"].idxmax()]
    seed_worst = m.max(axis=1)
    grid = m.mean(axis=1)
    ddof = 1 if len(m) > 1 else 0
    return {"config": int(w["config"]), "worst_config_label": w["config_label"],
            "worst_mean_cost": float(w["mean_cost"]),
            "worst_std_cost": float(w["std_cost"]),
            "seed_worst_mean": float(seed_worst.mean()),
            "seed_worst_std": float(seed_worst.std(ddof=ddof)) if ddof else np.nan,
            "grid_mean": float(grid.mean()),
            "grid_std": float(grid.std(ddof=ddof)) if ddof else np.nan,
            "seeds": len(m)}


def _improvement_rows(env: str, protocol: str, matrices: dict[str, np.ndarray],
                      reference: str, boot: _Bootstrap) -> list[dict]:
    """P(``reference`` has the lower cost) against each other algorithm of ``matrices``."""
    rows = []
    for base in matrices:
        if base == reference:
            continue
        point, lo, hi = improvement_interval(
            matrices[reference], matrices[base], reps=boot.reps, confidence=boot.confidence,
            rng=boot.rng("poi", env, protocol, reference, base))
        rows.append({"env": env, "protocol": protocol, "algo": reference,
                     "baseline": base, "probability": point, "ci_low": lo,
                     "ci_high": hi, "seeds": len(matrices[reference]),
                     "baseline_seeds": len(matrices[base])})
    return rows


def _curves(study: Study, env: str, points: int) -> list[pd.DataFrame]:
    """Each algorithm's learning curve of the env (``learning_curve``), those with points."""
    out = []
    for algo in study.algos(env):
        c = learning_curve(study, env, algo, points=points)
        if len(c):
            c.insert(0, "algo", algo)
            c.insert(0, "env", env)
            out.append(c)
    return out


def _frame(rows, columns) -> pd.DataFrame:
    """One table from its rows (frames or dicts); ``columns`` name an empty one's."""
    if not rows:
        return pd.DataFrame(columns=columns)
    if isinstance(rows[0], pd.DataFrame):
        return pd.concat(rows, ignore_index=True)
    return pd.DataFrame(rows)


# =========================================================================== figures
