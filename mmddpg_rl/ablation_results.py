"""An ablation's results: read from the tracking store, written as files, decided by a rule.

``export(cfg)`` writes ``results/ablations/<name>/``:

- ``runs.csv``: one row per finished, evaluated run (variant, env, seed, run id, the
  variant's overrides, nominal cost, disturbance-grid mean, final adversary force and
  saturation, the worst user-gradient spike, the fraction of batches with M1 ≤ 0 / M2 ≤ 0);
- ``curves.csv.gz``: every run's ``train/*`` histories (long format: metric, step, value);
- ``zero_action.csv``: the zero action's costs on the same evaluation episodes (the scale
  that makes the two envs' costs comparable);
- ``summary.md``: the table per (variant, env), the env-averaged scores, and the decision
  of :func:`decide` with the numbers it used;
- ``curves.png`` / ``.svg``: learning curve, user-gradient spikes and adversary force against
  training step, mean over seeds with the seeds' range.

The decision rule was written before any number of the ablation was seen (issue 14): the
variant with the lowest nominal cost averaged over the envs (each env's cost divided by its
zero-action cost) wins, unless its disturbance-grid mean (divided likewise) is worse than
another variant's beyond seed noise: a 95 % bootstrap interval of the difference of means
(seeds resampled independently per variant) entirely above 0. Then the next variant by
nominal cost is tried.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from mlflow.tracking import MlflowClient
from tensordict.nn import TensorDictModule

from . import plots
from .ablation import results_dir, study_name
from .tracking import tracking_uri
from .envs import USER_ACTION, task_spec
from .errors import ConfigError
from .evaluation import evaluate
from .plots import plt  # plots first: the Agg backend
from .provenance import git_commit

NOMINAL = "eval/mismatch/nominal_cost"  # gear 1, damping 1, no force: nominal on both envs
GRID = "eval/disturbance/mean_cost"
CURVES = ("train/episode_discounted_cost", "train/adversary_norm", "train/adversary_saturation",
          "train/user_grad_norm", "train/user_grad_norm_median", "train/user_grad_norm_max",
          "train/M1", "train/M2", "train/M1_nonpositive", "train/M2_nonpositive",
          "train/M1_floored", "train/M2_floored")


# --------------------------------------------------------------------------- reading
def read_runs(cfg, uri: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(runs, curves) of every finished, evaluated run of the ablation's variants."""
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(cfg.mlflow.experiment)
    if exp is None:
        raise ConfigError(f"experiment {cfg.mlflow.experiment!r} is not in the store {uri}")
    rows, curves = [], []
    for variant, overrides in cfg.variants.items():
        found = client.search_runs(
            [exp.experiment_id],
            f"tags.study = '{study_name(cfg, variant)}' and attributes.status = 'FINISHED' "
            "and tags.evaluated = 'true'", max_results=10000)
        for r in found:
            t, m = r.data.tags, r.data.metrics
            if t.get("env") not in cfg.envs or r.data.params.get("total_steps") != str(cfg.total_steps):
                continue
            row = dict(variant=variant, env=t["env"], seed=int(t["seed"]), run_id=r.info.run_id,
                       overrides=" ".join(overrides), eps=float(r.data.params["algo.eps"]),
                       floor=float(r.data.params.get("algo.floor", 0.0)),
                       nominal_cost=m.get(NOMINAL), grid_mean=m.get(GRID))
            for key in CURVES:
                hist = client.get_metric_history(r.info.run_id, key)
                curves += [(variant, t["env"], int(t["seed"]), key, h.step, h.value) for h in hist]
            rows.append(row)
    runs = pd.DataFrame(rows)
    curves = pd.DataFrame(curves, columns=["variant", "env", "seed", "metric", "step", "value"])
    if runs.empty:
        raise ConfigError(f"no finished, evaluated runs of ablation {cfg.name!r} in {uri}")
    dup = runs.duplicated(["variant", "env", "seed"])
    if dup.any():
        raise ConfigError(f"ablation {cfg.name!r} has several runs of {runs[dup].iloc[0][['variant', 'env', 'seed']].tolist()}")
    return runs.sort_values(["variant", "env", "seed"]).reset_index(drop=True), curves


def run_summaries(runs: pd.DataFrame, curves: pd.DataFrame) -> pd.DataFrame:
    """Per run, from its histories: the end-of-training adversary, the worst gradient spike."""
    out = runs.copy()
    by = curves.groupby(["variant", "env", "seed", "metric"])
    last = curves.sort_values("step").groupby(["variant", "env", "seed", "metric"]).value.last()
    peak = by["value"].max()
    mean = by["value"].mean()

    def col(series, metric):
        s = series.xs(metric, level="metric") if metric in series.index.get_level_values(
            "metric") else pd.Series(dtype=float)
        return [s.get((v, e, k), np.nan) for v, e, k in zip(out.variant, out.env, out.seed)]

    out["final_adversary_norm"] = col(last, "train/adversary_norm")
    out["final_adversary_saturation"] = col(last, "train/adversary_saturation")
    out["worst_user_grad_norm"] = col(peak, "train/user_grad_norm_max")
    spikes = curves[curves.metric.isin(["train/user_grad_norm_max",
                                        "train/user_grad_norm_median"])]
    wide = spikes.pivot_table(index=["variant", "env", "seed", "step"], columns="metric",
                              values="value")
    ratio = pd.Series(dtype=float)
    if not wide.empty and wide.shape[1] == 2:
        ratio = (wide["train/user_grad_norm_max"] / wide["train/user_grad_norm_median"]
                 ).groupby(level=["variant", "env", "seed"]).max()
    out["worst_spike_ratio"] = [ratio.get((v, e, k), np.nan)
                                for v, e, k in zip(out.variant, out.env, out.seed)]
    out["frac_M1_nonpositive"] = col(mean, "train/M1_nonpositive")
    out["frac_M2_nonpositive"] = col(mean, "train/M2_nonpositive")
    return out


# --------------------------------------------------------------------------- zero action
def zero_action_costs(envs, episodes: int | None, seed: int = 0) -> pd.DataFrame:
    """The zero action's nominal cost and disturbance-grid mean on the evaluation's episodes."""
    rows = []
    for env in envs:
        dim = len(task_spec(env).arm_joints)  # one actuator per arm joint (SPEC §2)

        def zero(obs, dim=dim):
            return torch.zeros(*obs.shape[:-1], dim)

        actor = TensorDictModule(zero, in_keys=["observation"], out_keys=[USER_ACTION])
        res = {p: evaluate(actor, env, p, episodes=episodes, seed=seed, progress=False)
               for p in ("mismatch", "disturbance")}
        mm = res["mismatch"]
        nominal = mm[(mm.gear_scale == 1.0) & (mm.damping_scale == 1.0)]["mean_cost"].iloc[0]
        rows.append(dict(env=env, nominal_cost=float(nominal),
                         grid_mean=float(res["disturbance"]["mean_cost"].mean())))
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- the decision
def scores(runs: pd.DataFrame, zero: pd.DataFrame) -> pd.DataFrame:
    """Per (variant, seed): nominal cost and grid mean, each ÷ the env's zero-action value,
    averaged over the envs (seed k of each env paired; a seed missing an env is left out)."""
    z = zero.set_index("env")
    norm = runs.assign(
        nominal=runs.nominal_cost / runs.env.map(z.nominal_cost),
        grid=runs.grid_mean / runs.env.map(z.grid_mean))
    counts = norm.groupby(["variant", "seed"]).env.nunique()
    full = counts[counts == norm.env.nunique()].index
    per_seed = norm.groupby(["variant", "seed"])[["nominal", "grid"]].mean()
    return per_seed.loc[per_seed.index.isin(full)].reset_index()


def diff_interval(a: np.ndarray, b: np.ndarray, *, reps: int = 10000, seed: int = 0,
                  confidence: float = 0.95) -> tuple[float, float, float]:
    """mean(a) − mean(b) and its percentile-bootstrap interval, a and b resampled apart."""
    rng = np.random.default_rng(seed)
    da = a[rng.integers(len(a), size=(reps, len(a)))].mean(1)
    db = b[rng.integers(len(b), size=(reps, len(b)))].mean(1)
    lo, hi = np.quantile(da - db, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(a.mean() - b.mean()), float(lo), float(hi)


def decide(per_seed: pd.DataFrame) -> tuple[str, list[str]]:
    """The chosen variant and the reasoning, line by line (rule: module docstring)."""
    order = per_seed.groupby("variant").nominal.mean().sort_values()
    lines = ["Variants by env-averaged normalised nominal cost: " +
             ", ".join(f"{v} {s:.4f}" for v, s in order.items())]
    for cand in order.index:
        worse = []
        for other in order.index.drop(cand):
            d, lo, hi = diff_interval(per_seed[per_seed.variant == cand].grid.to_numpy(),
                                      per_seed[per_seed.variant == other].grid.to_numpy())
            lines.append(f"- grid mean {cand} − {other}: {d:+.4f} [{lo:+.4f}, {hi:+.4f}]")
            if lo > 0:
                worse.append(other)
        if not worse:
            lines.append(f"**{cand}**: lowest nominal cost among the variants whose grid mean "
                         "no other variant beats beyond seed noise.")
            return cand, lines
        lines.append(f"{cand} is beaten on the grid beyond seed noise by {worse}: next.")
    best = order.index[0]
    lines.append(f"every variant is beaten on the grid by another; {best} kept (lowest nominal)")
    return best, lines


# --------------------------------------------------------------------------- writing
def table(runs: pd.DataFrame, zero: pd.DataFrame) -> pd.DataFrame:
    cols = ["nominal_cost", "grid_mean", "final_adversary_norm", "final_adversary_saturation",
            "worst_user_grad_norm", "worst_spike_ratio", "frac_M1_nonpositive",
            "frac_M2_nonpositive"]
    g = runs.groupby(["env", "variant"])
    out = g[cols].mean().add_suffix("_mean").join(g[["nominal_cost", "grid_mean"]].std()
                                                  .add_suffix("_std"))
    out["seeds"] = g.size()
    out["worst_user_grad_norm_max"] = g.worst_user_grad_norm.max()
    z = zero.set_index("env").nominal_cost
    out["nominal_vs_zero"] = out.nominal_cost_mean / out.index.get_level_values("env").map(z)
    return out.reset_index()


def _fmt(x, digits=3):
    return "–" if pd.isna(x) else (f"{x:.{digits}g}" if abs(x) >= 1e4 or abs(x) < 1e-2
                                   else f"{x:.{digits}f}")


def markdown(cfg, tab: pd.DataFrame, per_seed: pd.DataFrame, zero: pd.DataFrame,
             choice: str, reasons: list[str], provenance: dict) -> str:
    lines = [f"# Ablation `{cfg.name}`: {cfg.algorithm}, {cfg.seeds} seeds trained together, "
             f"{cfg.total_steps} steps ({cfg.learning_starts} random), "
             f"{cfg.eval_episodes or 'paper'} evaluation episodes per configuration", "",
             "Provenance: " + "; ".join(f"{k} `{v}`" for k, v in provenance.items()) + ".", "",
             "Variants: " + "; ".join(f"`{v}` = `{' '.join(o)}`" for v, o in cfg.variants.items()),
             "", "Zero action on the same episodes: " + ", ".join(
                 f"{r.env} nominal {r.nominal_cost:.3f}, grid {r.grid_mean:.3f}"
                 for r in zero.itertuples()), "",
             "| env | variant | seeds | nominal cost (± sd) | ÷ zero action | disturbance-grid "
             "mean (± sd) | final ‖μ‖ | final saturation | worst user-grad norm (mean / max "
             "over seeds) | worst spike max/median | batches M1 ≤ 0 | batches M2 ≤ 0 |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in tab.itertuples():
        lines.append(
            f"| {r.env} | {r.variant} | {r.seeds} | {r.nominal_cost_mean:.3f} ± "
            f"{r.nominal_cost_std:.3f} | {r.nominal_vs_zero:.3f} | {r.grid_mean_mean:.3f} ± "
            f"{r.grid_mean_std:.3f} | {_fmt(r.final_adversary_norm_mean)} | "
            f"{_fmt(r.final_adversary_saturation_mean)} | {_fmt(r.worst_user_grad_norm_mean)} / "
            f"{_fmt(r.worst_user_grad_norm_max)} | {_fmt(r.worst_spike_ratio_mean)} | "
            f"{_fmt(r.frac_M1_nonpositive_mean, 2)} | {_fmt(r.frac_M2_nonpositive_mean, 2)} |")
    s = per_seed.groupby("variant")[["nominal", "grid"]].agg(["mean", "std", "count"])
    lines += ["", "Env-averaged, each env divided by its zero-action value (per seed, then "
              "over seeds):", "", "| variant | nominal | grid | seeds |", "|---|---|---|---|"]
    for v, r in s.iterrows():
        lines.append(f"| {v} | {r[('nominal', 'mean')]:.4f} ± {r[('nominal', 'std')]:.4f} | "
                     f"{r[('grid', 'mean')]:.4f} ± {r[('grid', 'std')]:.4f} | "
                     f"{int(r[('nominal', 'count')])} |")
    lines += ["", "## Decision", "", "Rule (written before the numbers, "
              "`mmddpg_rl/ablation_results.py`): lowest env-averaged normalised nominal cost, "
              "unless its normalised disturbance-grid mean is worse than another variant's "
              "beyond seed noise (95 % bootstrap interval of the difference of means, seeds "
              "resampled independently per variant, entirely above 0).", "", *reasons, "",
              f"Chosen: `{choice}`" if choice else "Chosen: none yet", "",
              "`worst user-grad norm` is the largest per-interval maximum of the norm of the "
              "user's gradient as the optimiser received it; `worst spike` the largest "
              "ratio of an interval's maximum to its median (1000 updates per interval).", ""]
    return "\n".join(lines)


def variant_labels(runs: pd.DataFrame) -> dict[str, str]:
    """``{variant: what it is}`` from the runs' ``eps`` and ``floor`` (the overrides), for
    the figure's legend: "ε = 1e-06, no floor", "ε = 1e-06, floor ρ = 0.1"."""
    out = {}
    for v, g in runs.groupby("variant", sort=False):
        eps, floor = float(g["eps"].iloc[0]), float(g["floor"].iloc[0])
        out[v] = f"ε = {eps:g}, " + (f"floor ρ = {floor:g}" if floor else "no floor")
    return out


def figure(curves: pd.DataFrame, path: Path, labels: dict[str, str] | None = None,
           title: str | None = None) -> None:
    """Learning curve, user-gradient spikes and adversary force per env and variant, mean
    over seeds with the seeds' range; ``labels`` name the variants in the one legend."""
    labels = labels or {}
    metrics = [("train/episode_discounted_cost", "training-episode discounted cost", False),
               ("train/user_grad_norm_max", "user gradient norm, max per 1000 updates", True),
               ("train/adversary_norm", "adversary force ‖μ(s)‖ (N), mean", False)]
    envs = sorted(curves.env.unique())
    fig, axes = plt.subplots(len(envs), len(metrics), figsize=(5 * len(metrics), 3.4 * len(envs)),
                             squeeze=False)
    # variants in the order of their labels' ε, the floor last: one colour each everywhere
    order = sorted(curves.variant.unique(), key=lambda v: (labels.get(v, v).count("floor ρ"),
                                                            _eps_of(labels.get(v, v)), v))
    colours = {v: f"C{i}" for i, v in enumerate(order)}
    for i, env in enumerate(envs):
        for j, (metric, label, log) in enumerate(metrics):
            ax = axes[i, j]
            data = curves[(curves.env == env) & (curves.metric == metric)]
            if metric == "train/episode_discounted_cost":  # per-episode: bin to 1000 steps
                data = data.assign(step=(data.step // 1000 + 1) * 1000)
            for variant in order:
                d = data[data.variant == variant]
                if d.empty:
                    continue
                per_seed = d.groupby(["step", "seed"]).value.mean().unstack()
                ax.plot(per_seed.index, per_seed.mean(1), color=colours[variant],
                        label=labels.get(variant, variant))
                ax.fill_between(per_seed.index, per_seed.min(1), per_seed.max(1), alpha=0.15,
                                color=colours[variant])
            ax.set_title(f"{env}: {label}", fontsize=10)
            ax.set_xlabel("env step (training)")
            ax.set_ylabel(label.split(",")[0] if j else "discounted cost", fontsize=8)
            if log:
                ax.set_yscale("log")
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.suptitle(title or "ablation: mean over seeds (line) and the seeds' range (band)")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=9,
               title="variant (MMDDPG's normaliser: ε added to the denominator; floor: "
                     "the denominator kept ≥ ρ × the batch's return scale)",
               title_fontsize=9, frameon=False)
    plots.save(fig, path)


def _eps_of(label: str) -> float:
    try:
        return float(label.split("ε = ")[1].split(",")[0])
    except (IndexError, ValueError):
        return float("inf")


def figure_title(name: str, algorithm: str, seeds: int) -> str:
    return (f"ablation {name}: {algorithm}'s normaliser variants, mean over {seeds} seeds "
            "(line) and the seeds' range (band)")


def redraw_figure(folder: str | Path) -> Path:
    """``curves.png``/``.svg`` of an exported ablation folder again, from its own
    ``curves.csv.gz`` and ``runs.csv`` (no store needed)."""
    folder = Path(folder)
    curves = pd.read_csv(folder / "curves.csv.gz")
    runs = pd.read_csv(folder / "runs.csv")
    seeds = int(runs.groupby(["variant", "env"]).size().max())
    figure(curves, folder / "curves", variant_labels(runs),
           figure_title(folder.name, "MMDDPG", seeds))
    return folder / "curves.png"


def export(cfg, uri: str | None = None, *, provenance: dict | None = None) -> Path:
    """Write the ablation's results folder from the store (see the module docstring)."""
    uri = tracking_uri(uri or cfg.mlflow.tracking_uri)
    runs, curves = read_runs(cfg, uri)
    runs = run_summaries(runs, curves)
    zero = zero_action_costs(cfg.envs, cfg.eval_episodes)
    per_seed = scores(runs, zero)
    counts = runs.groupby(["variant", "env"]).size()
    missing = [f"{v}/{e}" for v in cfg.variants for e in cfg.envs
               if counts.get((v, e), 0) < cfg.seeds]
    if missing:  # a partial export: the numbers so far, no decision yet
        choice, reasons = None, [f"Pending: {len(missing)} pieces not finished yet "
                                 f"({', '.join(missing)}); no variant is chosen from a part."]
    else:
        choice, reasons = decide(per_seed)
    tab = table(runs, zero)
    out = results_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    runs.to_csv(out / "runs.csv", index=False)
    curves.to_csv(out / "curves.csv.gz", index=False)
    zero.to_csv(out / "zero_action.csv", index=False)
    tab.to_csv(out / "summary.csv", index=False)
    (out / "summary.md").write_text(markdown(cfg, tab, per_seed, zero, choice, reasons,
                                             provenance or {}))
    (out / "decision.json").write_text(json.dumps(
        {"chosen": choice, "overrides": list(cfg.variants[choice]) if choice else None,
         "missing": missing}, indent=1) + "\n")
    figure(curves, out / "curves", variant_labels(runs),
           figure_title(cfg.name, cfg.algorithm.upper(), cfg.seeds))
    return out


def provenance(cfg) -> dict:
    """Which code trained and exported the results, and the command that reproduces them."""
    head, dirty = git_commit()
    head = (head[:7] + (" + local changes" if dirty else "")) if head else "unknown (no git)"
    return {"trained by commit": cfg.trained_commit or head, "exported by commit": head,
            "with the command": " ".join(["python recipes/ablation.py", *sys.argv[1:]])}
