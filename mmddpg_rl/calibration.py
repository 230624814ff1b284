"""Our DDPG against Stable-Baselines3 DDPG at equal budgets, on SB3's own episodes (SPEC §6).

SPEC §6 measured SB3 DDPG at the paper's settings after 10k, 25k and 50k env steps (5
training seeds, 50 nominal episodes with reset seeds 10000 + i) and asks that our DDPG land
within seed noise of these numbers at equal budgets, on the same episodes. The paper study
cannot show that: its runs train 100k steps and keep only their final policy.

``recipes/calibration.py`` does it in three steps, each skipping what is done:

1. **train**: a study (``recipes/study.py name=calibration algos=[ddpg] seeds=5``, trained
   together, ``total_steps`` = the largest budget) whose runs keep a checkpoint at every
   budget (``checkpoint_every`` = the budgets' gcd, all kept locally);
2. **evaluate** (``calibrate_study``): each run's user actor at each budget's checkpoint on
   SB3's episodes (``evaluation.calibration_costs``), logged to the run as the metric
   ``calibration/discounted_cost`` at the budget's step;
3. **report** (``calibration_table`` → ``write_calibration_report``): from the store alone
   (or the committed ``calibration.csv``), a table and a figure per env against SB3's.

The comparison per (env, budget): our mean over seeds minus SB3's, with a 95 % Welch
t-interval from the two samples' means, stds and sizes (SB3's are all SPEC gives). *Within
seed noise* when the interval holds 0; otherwise *lower (better)* or *higher (worse)*. Only
*higher* says our DDPG learns worse than SB3's at that budget.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from mlflow.tracking import MlflowClient
from scipy import stats

from .checkpoint import META, checkpoint_steps, load_user_policy
from .errors import ConfigError, bad_value
from .evaluation import calibration_costs
from .plots import plt, save  # plots first: the Agg backend
from .report import ENV_ORDER, ordered, search_runs
from .tracking import retry

#: SPEC §6: SB3 DDPG's discounted cost, mean and std over its training seeds, per budget
SB3_DDPG = {
    "reacher": {10_000: (6.20, 0.38), 25_000: (5.01, 0.44), 50_000: (5.12, 0.48)},
    "pusher": {10_000: (29.9, 2.6), 25_000: (31.7, 2.5), 50_000: (28.8, 4.3)},
}
SB3_SEEDS = 5
SB3_BUDGETS = (10_000, 25_000, 50_000)
METRIC = "calibration/discounted_cost"
WITHIN, LOWER, HIGHER = "within seed noise", "lower (better)", "higher (worse)"


def checkpoint_at(root: Path, budget: int) -> Path:
    """The checkpoint of run directory ``root`` taken at exactly ``budget`` env steps."""
    path = Path(root) / f"step_{budget:09d}"
    if not (path / META).exists():
        have = sorted(int(p.name[5:]) for p in checkpoint_steps(root))
        raise bad_value("budgets", budget, f"steps at which {root} holds a checkpoint: {have} "
                        "(train with checkpoint_every dividing every budget and "
                        "keep_checkpoints covering them: recipes/calibration.py does)")
    return path


def study_runs(client: MlflowClient, experiment: str, study: str) -> list:
    """The study's finished DDPG runs, newest of each (env, seed)."""
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise bad_value("mlflow.experiment", experiment, "an experiment of the store")
    found = search_runs(client, exp.experiment_id, f"tags.study = '{study}' and "
                        "tags.algo = 'ddpg' and attributes.status = 'FINISHED'")
    newest = {}
    for run in found:  # newest first
        newest.setdefault((run.data.tags["env"], int(run.data.tags["seed"])), run)
    return [newest[k] for k in sorted(newest)]


def calibrate_study(tracking_uri: str, experiment: str, study: str,
                    budgets: Sequence[int]) -> dict[str, list[str]]:
    """Step 2: every run of ``study`` not yet played at a budget is played on SB3's
    episodes from its checkpoint there; ``{"played": [...], "done": [...]}`` of
    ``env/seedN@budget`` names."""
    client = MlflowClient(tracking_uri=tracking_uri)
    runs = study_runs(client, experiment, study)
    if not runs:
        raise ConfigError(f"study {study!r} has no finished DDPG run in {tracking_uri} "
                          "(run the train step first)")
    out = {"played": [], "done": []}
    for run in runs:
        env, seed = run.data.tags["env"], int(run.data.tags["seed"])
        have = {m.step for m in client.get_metric_history(run.info.run_id, METRIC)}
        for budget in budgets:
            name = f"{env}/seed{seed}@{budget}"
            if budget in have:
                out["done"].append(name)
                continue
            path = checkpoint_at(Path(run.data.tags["checkpoint_dir"]), budget)
            actor, _ = load_user_policy(path, key="budgets", label=f"{name}: {path}")
            cost = float(calibration_costs(actor, env)["discounted_cost"].mean())
            retry(client.log_metric, run.info.run_id, METRIC, cost, step=budget)
            out["played"].append(name)
    return out


def calibration_table(tracking_uri: str, experiment: str, study: str) -> pd.DataFrame:
    """Per run and budget: ``env``, ``budget``, ``seed``, ``discounted_cost``, ``run_id``
    (from the store alone)."""
    client = MlflowClient(tracking_uri=tracking_uri)
    rows = [{"env": r.data.tags["env"], "budget": int(m.step), "seed": int(r.data.tags["seed"]),
             "discounted_cost": m.value, "run_id": r.info.run_id}
            for r in study_runs(client, experiment, study)
            for m in client.get_metric_history(r.info.run_id, METRIC)]
    if not rows:
        raise ConfigError(f"study {study!r} has no {METRIC} in {tracking_uri} (run the "
                          "evaluate step first)")
    return (pd.DataFrame(rows).drop_duplicates(["env", "budget", "seed"], keep="last")
            .sort_values(["env", "budget", "seed"]).reset_index(drop=True))


def welch(mean_a, std_a, n_a, mean_b, std_b, n_b, confidence=0.95) -> tuple[float, float, float]:
    """``(difference, low, high)`` of means a − b: Welch's t-interval from summaries."""
    va, vb = std_a ** 2 / n_a, std_b ** 2 / n_b
    se = math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va ** 2 / (n_a - 1) + vb ** 2 / (n_b - 1))
    half = stats.t.ppf(0.5 + confidence / 2, dof) * se
    d = mean_a - mean_b
    return d, d - half, d + half


def compare(table: pd.DataFrame) -> pd.DataFrame:
    """Per (env, budget): our mean, std and seeds, SB3's, the difference's interval, the
    relation (``WITHIN``, ``LOWER``, ``HIGHER``; empty where SB3 has no number)."""
    rows = []
    order = {env: i for i, env in enumerate(ordered(table["env"].unique(), ENV_ORDER))}
    groups = table.groupby(["env", "budget"], sort=True)
    for (env, budget), g in sorted(groups, key=lambda kv: (order[kv[0][0]], kv[0][1])):
        x = g["discounted_cost"].to_numpy()
        row = {"env": env, "budget": int(budget), "seeds": len(x), "mean": x.mean(),
               "std": x.std(ddof=1) if len(x) > 1 else np.nan}
        ref = SB3_DDPG.get(env, {}).get(int(budget))
        if ref is not None and len(x) > 1:
            d, lo, hi = welch(row["mean"], row["std"], len(x), ref[0], ref[1], SB3_SEEDS)
            row.update(sb3_mean=ref[0], sb3_std=ref[1], diff=d, diff_low=lo, diff_high=hi,
                       relation=HIGHER if lo > 0 else LOWER if hi < 0 else WITHIN)
        rows.append(row)
    return pd.DataFrame(rows)


def figure(table: pd.DataFrame, env: str):
    """Cost against budget: each of our seeds, our mean ± std, SB3's mean ± std."""
    t = table[table["env"] == env]
    summary = compare(t)
    fig, ax = plt.subplots(figsize=(6, 4))
    budgets = summary["budget"].to_numpy() / 1000
    width = 0.02 * (budgets.max() - budgets.min() or 1)
    ax.scatter(t["budget"] / 1000 - width, t["discounted_cost"], s=12, color="C0", alpha=0.5,
               label="ours, per seed")
    ax.errorbar(budgets - width, summary["mean"], yerr=summary["std"], fmt="o-", color="C0",
                capsize=4, label="ours (mmddpg_rl DDPG), mean ± std over seeds")
    if "sb3_mean" in summary:
        ref = summary.dropna(subset=["sb3_mean"])
        ax.errorbar(ref["budget"] / 1000 + width, ref["sb3_mean"], yerr=ref["sb3_std"],
                    fmt="s--", color="C3", capsize=4,
                    label=f"SB3 DDPG (SPEC §6), mean ± std over {SB3_SEEDS} seeds")
    ax.set_xlabel("env steps (thousands)")
    ax.set_ylabel("discounted cost, 50 reference episodes (lower is better)")
    ax.set_title(f"{env}: our DDPG vs SB3 DDPG at equal budgets")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def markdown(table: pd.DataFrame, study: str) -> str:
    summary = compare(table)
    lines = ["# Our DDPG against SB3 DDPG at equal budgets (SPEC §6)", "",
             f"Study `{study}` by `python recipes/calibration.py` (`mmddpg_rl/calibration.py`)"
             f": its runs' `{METRIC}` in the MLflow store, or the `calibration.csv` beside "
             "this file (`steps=[report] from_csv=...`). Discounted cost (γ = 0.99, lower "
             "is better) on SB3's own episodes: 50 nominal episodes, no force, reset seeds "
             "10000 + i. SB3 DDPG's numbers are SPEC §6's (5 training seeds). Difference: our "
             "mean minus SB3's, 95 % Welch t-interval; *within seed noise* when it holds 0.",
             "", "| env | env steps | our seeds | ours: mean ± std | SB3 DDPG: mean ± std | "
             "ours − SB3 [95 % CI] | relation |", "|---|---|---|---|---|---|---|"]
    for r in summary.itertuples():
        sb3 = (f"{r.sb3_mean:.2f} ± {r.sb3_std:.2f}" if not pd.isna(getattr(r, "sb3_mean", np.nan))
               else "")
        diff = (f"{r.diff:+.2f} [{r.diff_low:+.2f}, {r.diff_high:+.2f}]"
                if sb3 else "")
        lines.append(f"| {r.env} | {r.budget:,} | {r.seeds} | {r.mean:.2f} ± {r.std:.2f} | "
                     f"{sb3} | {diff} | {getattr(r, 'relation', '') if sb3 else ''} |")
    return "\n".join(lines) + "\n"


def write_calibration_report(table: pd.DataFrame, out: str | Path, study: str) -> list[Path]:
    """``calibration.md``, ``calibration.csv`` (the per-seed table: the report again from
    it with ``from_csv=``) and a figure per env (PNG, SVG) under ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "calibration.md", out / "calibration.csv"]
    files[0].write_text(markdown(table, study))
    table.to_csv(files[1], index=False, float_format="%.17g")
    for env in ordered(table["env"].unique(), ENV_ORDER):
        files += [Path(p) for p in save(figure(table, env), out / f"calibration_{env}")]
    return files


STEPS = ("train", "evaluate", "report")


def check_config(cfg) -> None:
    """Every bad setting is named before any work."""
    for env in cfg.envs:
        if env not in SB3_DDPG:
            raise bad_value("env", env, f"a task with SB3 reference numbers (SPEC §6): one of "
                            f"{sorted(SB3_DDPG)}")
    if not cfg.budgets or any(isinstance(b, bool) or not isinstance(b, int) or b <= 0
                              for b in cfg.budgets):
        raise bad_value("budgets", list(cfg.budgets), "a list of env step counts > 0")
    if isinstance(cfg.seeds, bool) or not isinstance(cfg.seeds, int) or cfg.seeds < 2:
        raise bad_value("seeds", cfg.seeds, "an integer >= 2 (a std over seeds needs two)")
    unknown = [s for s in cfg.steps if s not in STEPS]
    if unknown or not cfg.steps:
        raise bad_value("steps", list(cfg.steps), f"a non-empty list of {list(STEPS)}")
    if cfg.from_csv and list(cfg.steps) != ["report"]:
        raise bad_value("from_csv", cfg.from_csv, "only with steps=[report]")


def train_arguments(cfg) -> list[str]:
    """``recipes/study.py``'s arguments for the train step: DDPG, the seeds together, a
    checkpoint at every budget, every one kept locally (only the final one in MLflow)."""
    every = math.gcd(*cfg.budgets)
    keep = max(cfg.budgets) // every + 1
    overrides = [f"checkpoint_every={every}", f"keep_checkpoints={keep}",
                 "keep_artifact_checkpoints=0", *cfg.train_overrides]
    args = [f"name={cfg.name}", f"envs=[{','.join(cfg.envs)}]", "algos=[ddpg]",
            f"seeds={cfg.seeds}", f"total_steps={max(cfg.budgets)}", "eval_episodes=1",
            f"jobs={cfg.jobs}", "bundle=null",
            "train_overrides=[" + ",".join(json.dumps(o) for o in overrides) + "]"]
    if cfg.mlflow.tracking_uri:
        args.append(f"mlflow.tracking_uri={cfg.mlflow.tracking_uri}")
    return args + [f"mlflow.experiment={cfg.mlflow.experiment}"]


__all__ = ["SB3_DDPG", "calibrate_study", "calibration_table",
           "check_config", "checkpoint_at", "compare", "train_arguments", "write_calibration_report"]
