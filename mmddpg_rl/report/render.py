"""The report's figures and markdown, written to a directory and optionally logged to
MLflow."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from mlflow.tracking import MlflowClient

from .. import plots
from ..bundle_format import versions_of
from ..config import DEFAULT_EXPERIMENT
from ..envs import TASKS
from ..plots import plt
from ..tracking import ensure_experiment, retry
from ..tracking import tracking_uri as default_tracking_uri
from .common import ALGO_ORDER, ordered, algo_label
from .loading import ATTACK_CONDITIONS, Study
from .statistics import Tables, compute_tables, score_matrix


def attack_figure(tables: Tables, env: str):
    """The env's attack bars: one panel per bound, one group per algorithm, one bar per
    condition (nominal / random force / trained attacker), mean ± 1 std over seeds;
    ``None`` when no run of the env was attacked."""
    t = tables.attack[tables.attack["env"] == env]
    if t.empty:
        return None
    rows = []
    for _, r in t.iterrows():
        rows += [{"group": algo_label(r["algo"]), "bound": float(r["bound"]),
                  "condition": c, "mean": r[f"{c}_cost"],
                  "std": r[f"{c}_cost_std"]} for c in ATTACK_CONDITIONS]
    seeds = "/".join(map(str, sorted({int(s) for s in t["seeds"]})))
    fig = plots.attack_bars(pd.DataFrame(rows), env, group="group", panel="bound",
                            title=f"{env}: trained attacker vs random force — mean ± 1 std "
                                  f"over {seeds} seeds")
    fig.axes[0].set_ylabel("discounted cost (lower is better)")
    for ax in fig.axes:
        ax.set_xlabel("algorithm")
    return fig


def _condition_label(env: str, condition: str) -> str:
    return {"attacker": "trained attacker", "worst": "worst case"}.get(
        condition, condition.replace("_", " "))


def worst_figure(tables: Tables, env: str):
    """The env's worst case: one panel per bound, one group per algorithm, one bar per
    attacker (the trained attacker, each family member, the worst case), the rise in %
    (mean ± 1 std over seeds); ``None`` without a worst case."""
    w = tables.worst[tables.worst["env"] == env] if len(tables.worst) else tables.worst
    if w.empty:
        return None
    bounds = sorted(w["bound"].unique())
    algos = ordered(w["algo"].unique(), ALGO_ORDER)
    conditions = list(dict.fromkeys(w["condition"]))
    x = np.arange(len(algos))
    width = 0.8 / len(conditions)
    fig, axes = plt.subplots(1, len(bounds), squeeze=False, sharey=False,
                             figsize=(min(3.2 * len(bounds), 12) + 2.2, 3.8))
    for ax, bound in zip(axes[0], bounds):
        sub = w[w["bound"] == bound]
        for i, c in enumerate(conditions):
            t = sub[sub["condition"] == c].set_index("algo").reindex(algos)
            ax.bar(x + (i - (len(conditions) - 1) / 2) * width, 100 * t["rise"], width,
                   yerr=100 * t["rise_std"].fillna(0), capsize=2,
                   label=_condition_label(env, c),
                   color="black" if c == "worst" else None)
        ax.set_xticks(x, [algo_label(al) for al in algos], rotation=30, ha="right",
                      fontsize=8)
        ax.set_title(f"bound {bound:g} N per axis", fontsize=10)
        ax.axhline(0.0, color="black", linewidth=0.5)
    axes[0][0].set_ylabel("rise of cost over nominal (%)")
    seeds = "/".join(map(str, sorted({int(s) for s in w["seeds"]})))
    fig.suptitle(f"{env}: worst case = strongest of the trained attacker and the "
                 f"state-feedback family — mean ± 1 std over {seeds} seeds", fontsize=10)
    axes[0][-1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.005, 1.0))
    fig.tight_layout()
    return fig


def _force_columns(table: pd.DataFrame) -> list[str]:
    return [c for c in ("mean_magnitude", "std", "std_x", "std_y", "std_z") if c in table]


def nominal_config(study: Study, env: str) -> int | None:
    """The disturbance grid's no-force configuration (every force column 0), if it has one."""
    t = study.tables.get((env, "disturbance"))
    if t is None or t.empty:
        return None
    grid = t.drop_duplicates("config").sort_values("config")
    cols = _force_columns(grid)
    hit = grid[(grid[cols] == 0).all(axis=1)] if cols else grid.iloc[:0]
    return int(hit["config"].iloc[0]) if len(hit) else None


def change_from_nominal(study: Study, env: str) -> dict[str, pd.DataFrame] | None:
    """Per algorithm label, each disturbance configuration's change of cost from the
    no-force one, per seed (the same seed's policy, the same reset seeds), then mean and std
    over seeds: ``config``, ``mean_cost``, ``std_cost``, ``nominal`` (the across-seed mean
    no-force cost) and the configuration columns. ``None`` without a no-force cell."""
    c0 = nominal_config(study, env)
    if c0 is None:
        return None
    t = study.tables[(env, "disturbance")]
    grid = t.drop_duplicates("config").sort_values("config").reset_index(drop=True)
    out = {}
    for algo in ordered(t["algo"].unique(), ALGO_ORDER):
        m = score_matrix(study, env, "disturbance", algo)
        d = m - m[:, [c0]]
        f = grid[["config", *_force_columns(grid)]].copy()
        f["mean_cost"] = d.mean(axis=0)
        f["std_cost"] = d.std(axis=0, ddof=1) if len(d) > 1 else np.nan
        f["nominal"] = float(m[:, c0].mean())
        out[algo_label(algo)] = f
    return out


def flat_grid_note(study: Study, tables: Tables, env: str, protocol: str) -> str | None:
    """A sentence when the grid moves every algorithm's across-seed mean cost by less than
    its seeds' standard error: then the "worst configuration" is picked by noise."""
    a = tables.across_seeds
    sub = a[(a["env"] == env) & (a["protocol"] == protocol)]
    if sub.empty:
        return None
    moves, errors = {}, {}
    for algo, g in sub.groupby("algo", sort=False):
        moves[algo] = float(np.ptp(g["mean_cost"]))
        errors[algo] = float((g["std_cost"] / np.sqrt(g["seeds"])).min())
    if not all(moves[x] < errors[x] for x in moves):
        return None
    n = sub["config"].nunique()
    return (f"{env} {protocol}: the grid moves each algorithm's across-seed mean cost by at "
            f"most {max(moves.values()):.2g} (max − min over its {n} configurations), less "
            f"than the standard error of that mean over seeds (at least "
            f"{min(errors.values()):.2g}); its \"worst configuration\" is noise, not a "
            "harder force.")


def make_figures(study: Study, tables: Tables) -> dict[str, object]:
    """``{file stem: matplotlib Figure}``: per env the disturbance bars, the mismatch
    heatmaps (one colour scale shared by the env's algorithms), the learning curves and,
    when runs of it were attacked, the attack bars (``attack_<env>``)."""
    figs = {}
    a = tables.across_seeds
    for env in study.envs:
        for protocol in study.protocols(env):
            sub = a[(a["env"] == env) & (a["protocol"] == protocol)]
            algos = ordered(sub["algo"].unique(), ALGO_ORDER)
            per_algo = {algo_label(al): sub[sub["algo"] == al].sort_values("config")
                        for al in algos}
            seeds = sorted({int(s) for s in sub["seeds"]})
            seeds_txt = "/".join(map(str, seeds))
            if protocol == "disturbance":
                change = change_from_nominal(study, env)
                if change is None:
                    fig = plots.disturbance_bars(
                        per_algo, env, ylabel="discounted cost (lower is better)",
                        title=f"{env}: constant force per episode — mean ± 1 std over "
                              f"{seeds_txt} seeds")
                else:  # a grid with a no-force cell: how far each force moves the cost
                    share = max(float((f["mean_cost"].abs() / f["nominal"]).max())
                                for f in change.values())
                    fig = plots.disturbance_bars(
                        change, env, ylabel="change of discounted cost from no force",
                        title=f"{env}: change of cost from no force (m = 0, σ = 0), per seed, "
                              f"mean ± 1 std over {seeds_txt} seeds; every mean within "
                              f"{100 * share:.2g} % of the no-force cost")
                    fig.axes[0].axhline(0.0, color="black", linewidth=0.6)
                figs[f"disturbance_{env}"] = fig
            else:
                vmin, vmax = float(sub["mean_cost"].min()), float(sub["mean_cost"].max())
                fig = plots.mismatch_heatmaps(per_algo, env, vmin=vmin, vmax=vmax)
                heat_axes = fig.axes[:len(per_algo)]  # the last axes is the colour bar
                left = heat_axes[0].get_position().x0
                right = heat_axes[-1].get_position().x1
                what = "mass × friction" if protocol == "mass_friction" else "model mismatch"
                fig.suptitle(f"{env}: {what}, mean over {seeds_txt} seeds "
                             "(shared colour scale; lower is better)", fontsize=10,
                             x=(left + right) / 2)
                figs[f"{protocol}_{env}"] = fig  # mismatch_<env>, mass_friction_<env>
        c = tables.curves
        c = c[c["env"] == env]
        if len(c):
            curves = {algo_label(al): c[c["algo"] == al]
                      for al in ordered(c["algo"].unique(), ALGO_ORDER)}
            fig = plots.learning_curves(curves, env,
                                        metric="training-episode discounted cost")
            fig.axes[0].set_title(f"{env}: training episodes (exploration and the "
                                  "algorithm's adversary on), mean ± 1 std over seeds",
                                  fontsize=9)
            figs[f"learning_{env}"] = fig
        fig = attack_figure(tables, env)
        if fig is not None:
            figs[f"attack_{env}"] = fig
        fig = worst_figure(tables, env)
        if fig is not None:
            figs[f"worst_{env}"] = fig
    return figs


def _nominal_eval(tables: Tables, env: str) -> dict[str, float]:
    """Per algorithm, the across-seed mean cost of the mismatch grid's nominal cell."""
    a = tables.across_seeds
    sub = a[(a["env"] == env) & (a["protocol"] == "mismatch")]
    if sub.empty or "gear_scale" not in sub:
        return {}
    sub = sub[(sub["gear_scale"] == 1) & (sub["damping_scale"] == 1)]
    return dict(zip(sub["algo"], sub["mean_cost"]))


def figure_captions(study: Study, tables: Tables) -> dict[str, str]:
    """``{figure stem: caption}`` for ``results.md``: what each figure shows, its axes and
    units, and what not to read into it."""
    out = {}
    for env in study.envs:
        seeds = "/".join(map(str, sorted({int(x) for x in tables.across_seeds.loc[
            tables.across_seeds["env"] == env, "seeds"]})))
        captions = {"disturbance": _disturbance_caption(study, env, seeds),
                    "mismatch": _grid_caption(study, env, seeds, "mismatch"),
                    "mass_friction": _grid_caption(study, env, seeds, "mass_friction"),
                    "learning": _learning_caption(tables, env),
                    "attack": _attack_caption(tables, env),
                    "worst": _worst_caption(tables, env)}
        out.update({f"{kind}_{env}": text for kind, text in captions.items() if text is not None})
    return out


def _disturbance_caption(study: Study, env: str, seeds: str) -> str | None:
    change = change_from_nominal(study, env)
    if change is not None:
        share = max(float((f["mean_cost"].abs() / f["nominal"]).max())
                    for f in change.values())
        return (
            f"{env}, force grid: each configuration's change of discounted cost from the "
            "no-force configuration (m = 0, σ = 0), per training seed (the same policy on "
            f"the same reset seeds), mean ± 1 std over {seeds} seeds. x: the constant "
            "force held for the whole episode, mean magnitude m (N, direction uniform) "
            f"and isotropic std σ (N). Every mean change is within {100 * share:.2g} % "
            "of the no-force cost: this grid hardly moves any policy's cost, so the "
            "bars rank nothing.")
    if (env, "disturbance") in study.tables:
        return (
            f"{env}, force grid: mean discounted cost per configuration (lower is "
            "better), mean ± 1 std over seeds of each seed's mean over its episodes. x: "
            "the constant force drawn once per episode, zero mean, per-axis std σ = "
            f"[{_axes_of(env)}] (N).")
    return None


#: each model grid's caption head and axes (after "<env>, ")
_GRID_CAPTIONS = {
    "mismatch": ("model mismatch", "(actuator gear scale, arm joint damping scale)"),
    "mass_friction": ("mass × friction (RARL's test conditions)",
                      "(body mass scale, geom sliding friction scale)"),
}
_GRID_AFTER = {"mismatch": "", "mass_friction": " (every body's mass with its inertia, every "
               "geom's friction)"}


def _grid_caption(study: Study, env: str, seeds: str, protocol: str) -> str | None:
    if (env, protocol) not in study.tables:
        return None
    what, axes = _GRID_CAPTIONS[protocol]
    return (
        f"{env}, {what}: mean discounted cost over {seeds} seeds per {axes}, both × the "
        f"nominal model's value{_GRID_AFTER[protocol]}, no force; the number in a cell is "
        "its mean; one colour scale for all algorithms. Lower is better.")


def _last_training_ratios(tables: Tables, env: str, c: pd.DataFrame) -> list[str]:
    """Per algorithm, its last training cost ÷ its nominal evaluation cost: how far the
    training episodes' costs are from the evaluation's."""
    nominal = _nominal_eval(tables, env)
    ratios = []
    for algo in ordered(c["algo"].unique(), ALGO_ORDER):
        last = c[c["algo"] == algo].sort_values("step")["mean"].dropna()
        if len(last) and nominal.get(algo):
            ratios.append(f"{algo_label(algo)} {last.iloc[-1] / nominal[algo]:.2g}×")
    return ratios


def _learning_caption(tables: Tables, env: str) -> str | None:
    c = tables.curves[tables.curves["env"] == env]
    if not len(c):
        return None
    ratios = _last_training_ratios(tables, env, c)
    return (
        f"{env}, learning curves: the discounted cost of the training episodes, mean "
        "± 1 std over seeds against env steps. These episodes are played with "
        "exploration noise and with the algorithm's own adversary acting (RARL's and "
        "MMDDPG's force, PR-DDPG's and NR-DDPG's action perturbation), so they are "
        "not the evaluation's costs and a curve above another is no ranking"
        + (": the last training cost is " + ", ".join(ratios) + " the algorithm's "
           "nominal evaluation cost (no force, no noise). PR-DDPG's curve sits "
           "highest because its adversary perturbs the executed action throughout "
           "training." if ratios else "."))


def _attack_caption(tables: Tables, env: str) -> str | None:
    if tables.attack.empty or not (tables.attack["env"] == env).any():
        return None
    return (
        f"{env}, trained attacker (docs/attack.md): per bound b (N per force axis; "
        "the force lies in [−b, b] on each axis, every step), each algorithm's mean "
        "discounted cost with no force, with a uniform random force each step, and "
        "against a DDPG attacker trained on the frozen policy; mean ± 1 std over "
        "seeds. Lower is better.")


def _worst_caption(tables: Tables, env: str) -> str | None:
    if not len(tables.worst) or not (tables.worst["env"] == env).any():
        return None
    return (
        f"{env}, worst case (docs/attack.md, \"The worst case\"): per bound, each "
        "algorithm's rise of cost over nominal (the attacker's mean cost minus the "
        "nominal one, over the nominal one's magnitude, in %) under the trained attacker "
        "(the mean over its "
        "attacker seeds), "
        "under each simple state-feedback attacker of the task's family (each step "
        "the full bound along the sign of a direction from the current state: "
        + "; ".join(f"{m.name.replace('_', ' ')}: {m.note}" for m in _family(env))
        + "), and under the worst case (black: per policy the strongest of the "
        "trained attacker's seeds and the family, by mean cost over the same 100 "
        "episodes); mean ± 1 std over seeds. Panels have their own scales. Claim A "
        "is judged on the worst case.")


def _family(env: str):
    task = TASKS.get(env)
    return task.family if task is not None else ()


def versions_lines(bundle: Path, unrecorded: str, reevaluated: Callable[[dict, str, int], str]
                   ) -> list[str]:
    """``## Versions``: what ``bundle`` records of the installs behind its numbers, no
    invented provenance (runs that record none: ``(<n> <unrecorded>)``); each re-evaluation
    worded by ``reevaluated(entry, versions, runs)``. The report and CLAIMS.md were
    published with their own wording, which this keeps."""
    v = versions_of(bundle)
    lines = ["## Versions", ""]
    for what, runs in v["trained"].items():
        lines.append(f"- trained and evaluated under: {what} ({len(runs)} runs)"
                     if what != "not recorded" else
                     f"- trained and evaluated under: not recorded by the runs ({len(runs)} "
                     f"{unrecorded})")
    for e in v["reevaluated"]:
        ver = ", ".join(f"{k} {x}" for k, x in e["versions"].items())
        lines.append(reevaluated(e, ver, len(next(iter(e["changes"].values()))["runs"])))
    return lines + [""]


def _versions_lines(study: Study) -> list[str]:
    """What a bundle records of the installs behind its numbers (nothing for a store)."""
    if not str(study.tracking_uri).startswith("bundle:"):
        return []
    return versions_lines(
        Path(str(study.tracking_uri)[len("bundle:"):]),
        "runs, exported before runs recorded their versions",
        lambda e, ver, n: (f"- {e['env']} {' and '.join(e['protocols'])} tables re-evaluated "
                           f"({n} runs) under the lock (requirements/lock.txt): {ver}; commit "
                           f"{e['commit'][:12]}, `{e['command']}`"))


# =========================================================================== markdown
def fmt_num(v, digits: int = 2) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def fmt_pm(m, s, digits: int = 2) -> str:
    """A mean and its spread, ``m ± s``; the mean alone where there is no spread (one seed)."""
    return (fmt_num(m, digits) if s is None or not np.isfinite(s)
            else f"{fmt_num(m, digits)} ± {fmt_num(s, digits)}")


def fmt_ci(v, lo, hi, digits: int = 2) -> str:
    return f"{fmt_num(v, digits)} [{fmt_num(lo, digits)}, {fmt_num(hi, digits)}]"


def md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out + [""]


def markdown(study: Study, tables: Tables, figures: Sequence[str] = (),
             captions: dict[str, str] | None = None) -> str:
    """``results.md``: summary, P(MMDDPG better), per-configuration tables, figures (each
    with its caption from ``captions``, by file stem), runs."""
    captions = captions or {}
    conf = f"{100 * tables.confidence:g}%"
    lines = _preamble_lines(study, tables, conf) + _versions_lines(study) + _runs_lines(study)
    for env in study.envs:
        lines += [f"## {env}", ""]
        lines += _summary_lines(study, tables, env, conf)
        lines += _improvement_lines(tables, env, conf)
        lines += _attack_lines(tables, env, conf)
        lines += _worst_lines(tables, env, conf)
        lines += _configuration_lines(study, tables, env)
        lines += _figure_lines(env, figures, captions)
    lines += _run_id_lines(study)
    return "\n".join(lines)


def _preamble_lines(study: Study, tables: Tables, conf: str) -> list[str]:
    """The title, where the runs are from and what every number of the report means."""
    where = study.source or f"Store `{study.tracking_uri}`, experiment `{study.experiment}`"
    lines = [f"# Study report: {study.label}", "",
             f"{where}, study tag `{study.label}`: {len(study.runs)} finished, evaluated "
             "runs.", "",
             "All numbers are **discounted costs** (Σ γ^k c, γ = 0.99): **lower is better**. "
             "± is one standard deviation (ddof = 1) across training seeds of the per-seed "
             "mean over evaluation episodes (the paper's error bars). "
             f"IQM: interquartile mean over the seeds × configurations matrix of per-seed mean "
             f"costs, with a {conf} bootstrap percentile CI "
             f"({tables.reps} replicates, seed {tables.seed}; training seeds resampled "
             "jointly across configurations, since one seed's policy plays every "
             "configuration). P(MMDDPG better) = P(cost of MMDDPG < cost of the baseline) on "
             "one configuration, averaged over the grid (rliable's probability of "
             "improvement on negated costs, ties ½; > 0.5 favours MMDDPG), with the same "
             "bootstrap, each algorithm's seeds resampled independently of the other's.", ""]
    if len(tables.attack):
        lines += ["Trained attacker (docs/attack.md): per run and bound, the mean discounted "
                  "cost with no force (nominal), with a uniform random force in the bound's "
                  "box each step, and against a DDPG attacker trained on the frozen policy; "
                  "rise = the condition's mean cost minus the run's nominal mean cost, over "
                  "the nominal cost's magnitude (÷ nominal − 1 where costs are positive). Each "
                  "is a mean over seeds ± std, with the same seed bootstrap (one draw of "
                  "seeds for every column).", ""]
    if len(tables.worst):
        lines += ["Worst case (docs/attack.md, \"The worst case\"): on the same episodes "
                  "and bounds, each task's family of simple state-feedback attackers (its "
                  "definition's `attack_family`) is played too, and a policy's worst case at "
                  "a bound is the strongest attacker by mean cost: one of the trained "
                  "attacker's seeds or a family member. Claim A (CLAIMS.md) is judged on "
                  "the worst case.", ""]
    return lines


def _runs_lines(study: Study) -> list[str]:
    """``## Runs``: the seeds of each (env, algorithm)."""
    runs = study.runs
    return ["## Runs", ""] + md_table(["env", "algorithm", "seeds"], [
        [env, algo_label(algo), ", ".join(map(str, sorted(
            runs.loc[(runs["env"] == env) & (runs["algo"] == algo), "seed"])))]
        for env in study.envs for algo in study.algos(env)])


def _summary_lines(study: Study, tables: Tables, env: str, conf: str) -> list[str]:
    """The env's ``### Summary``: per (protocol, algorithm) the grid mean, the worst
    configuration, the per-seed worst case and the IQM; then a note per grid too flat to
    have a worst configuration."""
    w = tables.worst_case[tables.worst_case["env"] == env]
    q = tables.iqm[tables.iqm["env"] == env]
    rows = []
    for _, r in w.iterrows():
        iq = q[(q["protocol"] == r["protocol"]) & (q["algo"] == r["algo"])].iloc[0]
        rows.append([r["protocol"], algo_label(r["algo"]), r["seeds"],
                     fmt_pm(r["grid_mean"], r["grid_std"]),
                     f"{fmt_pm(r['worst_mean_cost'], r['worst_std_cost'])} "
                     f"({r['worst_config_label']})",
                     fmt_pm(r["seed_worst_mean"], r["seed_worst_std"]),
                     fmt_ci(iq["iqm"], iq["ci_low"], iq["ci_high"])])
    lines = ["### Summary", ""]
    lines += md_table(["protocol", "algorithm", "seeds", "grid mean ± std",
                       "worst configuration: mean ± std (config)",
                       "per-seed worst case: mean ± std", f"IQM [{conf} CI]"], rows)
    notes = [n for protocol in study.protocols(env)
             if (n := flat_grid_note(study, tables, env, protocol))]
    return lines + [f"Note: {n}" for n in notes] + ([""] if notes else [])


def _improvement_lines(tables: Tables, env: str, conf: str) -> list[str]:
    """The env's ``### P(MMDDPG better)``, one row per (protocol, baseline)."""
    p = tables.improvement[tables.improvement["env"] == env]
    lines = ["### P(MMDDPG better)", ""]
    if not len(p):
        return lines + ["Skipped: needs MMDDPG and at least one baseline on the same protocol.",
                        ""]
    return lines + md_table(
        ["protocol", "baseline", "seeds (MMDDPG / baseline)",
         f"P(cost MMDDPG < cost baseline) [{conf} CI]"],
        [[r["protocol"], algo_label(r["baseline"]), f"{r['seeds']} / {r['baseline_seeds']}",
          fmt_ci(r["probability"], r["ci_low"], r["ci_high"], 3)]
         for _, r in p.iterrows()])


def _configuration_lines(study: Study, tables: Tables, env: str) -> list[str]:
    """Per protocol of the env, every configuration's mean ± std across seeds, one column
    per algorithm."""
    a = tables.across_seeds[tables.across_seeds["env"] == env]
    lines = []
    for protocol in study.protocols(env):
        sub = a[a["protocol"] == protocol]
        algos = ordered(sub["algo"].unique(), ALGO_ORDER)
        by = {al: sub[sub["algo"] == al].set_index("config") for al in algos}
        lines += [f"### {protocol}: mean ± std across seeds per configuration", ""]
        rows = []
        for c in sorted(sub["config"].unique()):
            rows.append([by[algos[0]].loc[c, "config_label"]]
                        + [fmt_pm(by[al].loc[c, "mean_cost"], by[al].loc[c, "std_cost"])
                           if c in by[al].index else "—" for al in algos])
        lines += md_table(["configuration", *map(algo_label, algos)], rows)
    return lines


def _figure_lines(env: str, figures: Sequence[str], captions: dict[str, str]) -> list[str]:
    """The env's figures (``<kind>_<env>.png``), each with its caption when it has one."""
    lines = []
    for name in figures:
        if name.endswith(f"_{env}.png"):
            lines += [f"![{name}]({name})", ""]
            if Path(name).stem in captions:
                lines += [f"*{captions[Path(name).stem]}*", ""]
    return lines


def _run_id_lines(study: Study) -> list[str]:
    """The runs left out and why, then every run's id (the id it was trained under, for an
    imported run)."""
    runs = study.runs
    lines = []
    if study.notes:
        lines += ["## Runs left out", ""] + [f"- {n}" for n in study.notes] + [""]
    lines += ["## Run ids", ""]
    return lines + md_table(["env", "algorithm", "seed", "run id"],
                            [[r["env"], algo_label(r["algo"]), r["seed"],
                              f"`{r.get('source_run_id', r['run_id'])}`"]
                             for env in study.envs for algo in study.algos(env)
                             for _, r in runs[(runs["env"] == env) & (runs["algo"] == algo)]
                             .sort_values("seed").iterrows()])


def _attack_lines(tables: Tables, env: str, conf: str) -> list[str]:
    t = tables.attack[tables.attack["env"] == env]
    if t.empty:
        return []

    def ci(r, stat, scale=1.0, digits=2):
        return fmt_ci(scale * r[stat], scale * r[f"{stat}_ci_low"], scale * r[f"{stat}_ci_high"],
                   digits)

    rows = [[f"{r['bound']:g} N", algo_label(r["algo"]), r["seeds"],
             fmt_pm(r["nominal_cost"], r["nominal_cost_std"]),
             fmt_pm(r["random_cost"], r["random_cost_std"]),
             fmt_pm(r["attacker_cost"], r["attacker_cost_std"]),
             ci(r, "attacker_cost"), ci(r, "attacker_rise", 100, 1), ci(r, "random_rise", 100, 1)]
            for _, r in t.iterrows()]
    return ["### Trained attacker", ""] + md_table(
        ["bound", "algorithm", "seeds", "nominal: mean ± std", "random force: mean ± std",
         "trained attacker: mean ± std", f"attacker cost [{conf} CI]",
         f"attacker rise % [{conf} CI]", f"random-force rise % [{conf} CI]"], rows)


def _worst_lines(tables: Tables, env: str, conf: str) -> list[str]:
    w = tables.worst[tables.worst["env"] == env] if len(tables.worst) else tables.worst
    if w.empty:
        return []
    conditions = list(dict.fromkeys(w["condition"]))
    family = [c for c in conditions if c not in ("attacker", "worst")]
    rows = []
    for (bound, algo), g in w.groupby(["bound", "algo"], sort=False):
        by = g.set_index("condition")
        r = by.loc["worst"]
        rows.append([f"{bound:g} N", algo_label(algo), int(r["seeds"]),
                     fmt_ci(100 * by.loc["attacker", "rise"], 100 * by.loc["attacker", "rise_ci_low"],
                         100 * by.loc["attacker", "rise_ci_high"], 1)]
                    + [fmt_num(100 * by.loc[c, "rise"], 1) for c in family]
                    + [fmt_ci(100 * r["rise"], 100 * r["rise_ci_low"], 100 * r["rise_ci_high"], 1),
                       ", ".join(f"{_condition_label(env, c)} {int(by.loc[c, 'worst_seeds'])}"
                                 for c in conditions[:-1] if by.loc[c, "worst_seeds"])])
    total = w[w["condition"] != "worst"]
    beaten = int(total.loc[total["condition"] != "attacker", "worst_seeds"].sum())
    cells = int(w.loc[w["condition"] == "worst", "seeds"].sum())
    return ["### Worst case", "",
            f"Rise of cost over nominal, % (mean over seeds; the trained attacker and the "
            f"worst case with their {conf} CIs). The family's members: "
            + "; ".join(f"*{m.name.replace('_', ' ')}*: {m.note}" for m in _family(env))
            + f". A family member is the worst case in {beaten} of the {cells} (policy, "
            "bound) cells; the last column says which attacker was each seed's worst case.",
            ""] + md_table(
        ["bound", "algorithm", "seeds", f"trained attacker [{conf} CI]",
         *[c.replace("_", " ") for c in family], f"worst case [{conf} CI]",
         "worst case is (seeds)"], rows)


def write_report(study: Study, out_dir: str | Path, *, reps: int = 2000, seed: int = 0,
                 confidence: float = 0.95, curve_points: int = 100,
                 tables: Tables | None = None) -> list[Path]:
    """Write ``results.md``, ``results.csv`` and every figure (PNG + SVG) into ``out_dir``.

    Returns the files written. ``tables`` reuses an earlier ``compute_tables``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if tables is None:
        tables = compute_tables(study, reps=reps, seed=seed, confidence=confidence,
                                curve_points=curve_points)
    files: list[Path] = []
    for stem, fig in make_figures(study, tables).items():
        files += [Path(p) for p in plots.save(fig, out / stem)]
    csv = out / "results.csv"
    tables.tidy().to_csv(csv, index=False)
    md = out / "results.md"
    md.write_text(markdown(study, tables, [f.name for f in files if f.suffix == ".png"],
                           figure_captions(study, tables)) + "\n")
    return [md, csv, *files]


def log_report(files: Sequence[str | Path], *, tracking_uri: str | None = None,
               experiment: str = DEFAULT_EXPERIMENT, name: str = "all") -> str:
    """Log ``files`` under ``report/`` of the run tagged ``study_report=<name>`` (created on
    first use, reused after, so one study has one report run); returns its run id."""
    uri = default_tracking_uri(tracking_uri)
    client = MlflowClient(tracking_uri=uri)
    exp_id = ensure_experiment(uri, experiment)
    found = client.search_runs([exp_id], f"tags.study_report = '{name}'", max_results=1,
                               order_by=["attributes.start_time DESC"])
    if found:
        run_id = found[0].info.run_id
    else:
        run = retry(client.create_run, exp_id, run_name=f"report-{name}",
                     tags={"study_report": name})
        run_id = run.info.run_id
        retry(client.set_terminated, run_id, "FINISHED")
    for f in files:
        retry(client.log_artifact, run_id, str(f), "report")
    return run_id


def _axes_of(env: str) -> str:
    """The force components of ``env``'s grid, as its ``std_*`` columns name them."""
    task = TASKS.get(env)
    return ", ".join(task.axis_names) if task is not None else "…"
