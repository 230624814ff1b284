"""Evaluate a tracked training run: find its policy, run the protocols, store everything.

Used by ``recipes/evaluate.py`` and by training's ``evaluate_at_end``. Outputs per protocol:
``<protocol>.csv`` (one row per configuration), ``<protocol>_episodes.csv`` (one row per
episode), a figure (PNG + SVG), and ``eval/<protocol>/...`` metrics in the training run.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from mlflow.entities import Metric
from mlflow.tracking import MlflowClient

from . import plots
from .checkpoint import META, STATE, load_user_policy
from .config import PROJECT_ROOT
from .envs import TASKS, task_from_config, task_spec
from .errors import ConfigError, bad_value
from .evaluation import (PAPER_PROTOCOLS, PROTOCOLS, episode_frame, evaluate, protocol_grid,
                         worst_case)
from .evaluation.api import nominal_costs
from .evaluation.attack import (OUTPUT_TABLES, AttackResult, AttackSettings, attack,
                                attack_key, attack_table, check_bound, default_bounds)
from .evaluation.sampling import episode_draws
from .tracking import check_tracking_uri, open_store, retry, tracking_uri


def nominal_config(env, protocol: str) -> dict[str, float] | None:
    """The grid's nominal configuration (no force, nominal model), if the grid has one:
    Pusher's force grid, and every ``axis_std`` one, has no zero-force cell."""
    unit = {"mismatch": {"gear_scale": 1.0, "damping_scale": 1.0},
            "mass_friction": {"mass_scale": 1.0, "friction_scale": 1.0},
            "disturbance": {"mean_magnitude": 0.0, "std": 0.0}}[protocol]
    return unit if unit in protocol_grid(env, protocol) else None


def checkpoint_artifact(client: MlflowClient, run_id: str) -> str:
    """The run's final checkpoint artifact path, else its latest periodic one; a copy left
    incomplete (a kill mid-upload: its state or metadata missing) is never chosen."""
    try:
        entries = [a.path for a in client.list_artifacts(run_id, "checkpoints") if a.is_dir]
    except Exception as exc:
        raise ConfigError(f"run_id={run_id!r} is not a run in the tracking store ({exc})") from None

    def complete(path: str) -> bool:
        names = {Path(f.path).name for f in client.list_artifacts(run_id, path)}
        return {STATE, META} <= names

    steps = sorted((e for e in entries if e.startswith("checkpoints/step_")), reverse=True)
    candidates = (["checkpoints/final"] if "checkpoints/final" in entries else []) + steps
    for path in candidates:
        if complete(path):
            return path
    if candidates:
        raise ConfigError(f"run_id={run_id!r}: every checkpoint copy in its artifacts is "
                          f"incomplete ({', '.join(candidates)}); evaluate its local checkpoint "
                          "with checkpoint=<dir>, or resume the run to repair them")
    raise ConfigError(f"run_id={run_id!r} has no checkpoint artifacts (checkpoints/*): "
                      "was it trained with this library and did it reach a checkpoint?")


def resolve_policy(*, run_id: str | None = None, checkpoint: str | None = None,
                   uri: str | None = None):
    """``(user_actor, meta)`` from a checkpoint path, or from a run id's artifacts."""
    if (run_id is None) == (checkpoint is None):
        raise ConfigError("give exactly one of run_id=<mlflow run id> or checkpoint=<path>")
    check_tracking_uri(tracking_uri(uri))
    if checkpoint is not None:
        if not Path(checkpoint).exists():
            raise bad_value("checkpoint", checkpoint, "an existing checkpoint directory")
        return load_user_policy(checkpoint)
    client = open_store(tracking_uri(uri))
    path = checkpoint_artifact(client, run_id)
    with tempfile.TemporaryDirectory() as tmp:
        local = client.download_artifacts(run_id, path, tmp)
        try:  # errors name what the user gave, not the temporary copy
            return load_user_policy(local, label=f"run_id={run_id!r} (artifact {path})")
        except ConfigError as err:
            raise ConfigError(str(err).replace(str(local), path)) from None


def nominal_cost(actor, env: str, *, episodes: int = 50, seed: int = 0) -> np.ndarray:
    """Discounted cost of ``episodes`` deterministic episodes on the nominal task, no force."""
    return nominal_costs(actor, task_spec(env), episode_draws(seed, episodes)[0])


def summary_metrics(result: pd.DataFrame, env: str, protocol: str) -> dict[str, float]:
    cols = result.attrs["config_columns"]
    out = {
        f"eval/{protocol}/mean_cost": float(result["mean_cost"].mean()),
        f"eval/{protocol}/worst_cost": float(worst_case(result)["mean_cost"]),
    }
    nominal = nominal_config(env, protocol)
    if nominal is not None:
        mask = pd.Series(True, index=result.index)
        for k, v in nominal.items():
            mask &= result[k] == v
        out[f"eval/{protocol}/nominal_cost"] = float(result.loc[mask, "mean_cost"].iloc[0])
    for _, row in result.iterrows():
        name = "_".join(f"{c}{row[c]:g}" for c in cols)
        out[f"eval/{protocol}/{name}"] = float(row["mean_cost"])
    return out


#: Every protocol a run can be evaluated on: the paper's two, and the trained attacker
#: (``evaluation.attack``, optional: it trains one attacker per bound and seed).
RUN_PROTOCOLS = (*PROTOCOLS, "attack")


def attack_settings(attack: Mapping | None, seed: int) -> tuple[list[float] | None, object]:
    """``(bounds or None for the task's defaults, AttackSettings)`` from the ``attack``
    config node (``conf/evaluate.yaml``)."""
    a = dict(attack or {})
    bounds = a.pop("bounds", None)
    allowed = "null (the task's defaults) or a list of newtons per force axis"
    if bounds is not None and (isinstance(bounds, (str, bytes)) or not len(bounds)):
        raise bad_value("attack.bounds", bounds, allowed)
    try:  # every bound checked here, before any work, for evaluate and the study alike
        bounds = None if bounds is None else [check_bound(float(b)) for b in bounds]
    except ConfigError as err:
        raise ConfigError(f"attack.bounds: {err}") from None
    except (TypeError, ValueError):
        raise bad_value("attack.bounds", bounds, allowed) from None
    for key in ("attacker_seeds", "hidden"):
        if key in a:
            a[key] = tuple(a[key])
    known = set(AttackSettings.__dataclass_fields__) - {"algo", "seed"}
    unknown = sorted(set(a) - known)
    if unknown:
        raise bad_value(f"attack.{unknown[0]}", a[unknown[0]], f"keys from {sorted(known)}")
    settings = AttackSettings(**a, seed=seed)
    settings.check()
    return bounds, settings


#: Where ``attack_results`` keeps each finished bound until its caller has stored them all,
#: so a batch killed at its last bound reruns that bound only (each result sits under a key
#: of its policies, bound and settings, so batches never mix): ``$MMDDPG_ATTACK_PARTIAL``,
#: else ``<project>/checkpoints/attack_partial``.
ATTACK_PARTIAL_ENV = "MMDDPG_ATTACK_PARTIAL"


def attack_partial_dir() -> Path:
    return Path(os.environ.get(ATTACK_PARTIAL_ENV)
                or PROJECT_ROOT / "checkpoints" / "attack_partial")


def _saved_bounds(actors, env: str, bounds: list[float] | None, settings,
                  resume_dir: Path | None | str) -> list[tuple[float, Path | None]]:
    """Each bound of these attacks with the directory its result is saved in (``None``
    when ``resume_dir`` is ``None``; ``"default"``: ``attack_partial_dir()``)."""
    resume_dir = attack_partial_dir() if resume_dir == "default" else resume_dir
    return [(bound, None if resume_dir is None
             else Path(resume_dir) / attack_key(env, actors, bound, settings))
            for bound in bounds or default_bounds(env)]


def attack_results(actors, env: str, bounds: list[float] | None, settings, *,
                   progress: bool, resume_dir: Path | None | str = "default") -> list:
    """The attack protocol's attacks (``bounds, settings`` from ``attack_settings``) of
    ``actors``, one user actor or several attacked together (one batch): an
    ``AttackResult`` per bound.

    Each bound's result is saved under ``resume_dir`` as soon as it is done and read back
    by a rerun with the same policies and settings instead of attacking again (the same
    numbers: ``attack`` is deterministic); ``forget_attack_results`` removes them once the
    caller has stored the results. ``resume_dir``: ``"default"`` for
    ``attack_partial_dir()``, ``None`` to save nothing."""
    results = []
    for bound, saved in _saved_bounds(actors, env, bounds, settings, resume_dir):
        if saved is not None and (saved / "result.json").exists():
            if progress:
                print(f"attack {env} bound {bound:g} N: done before, read from {saved}",
                      flush=True)
            results.append(AttackResult.load(saved))
            continue

        def report(step, cost, bound=bound):
            print(f"attack {env} bound {bound:g} N: step {step}/{settings.steps} "
                  f"train cost {cost:.3f}", flush=True)
        results.append(attack(env, actors, bound=bound, settings=settings,
                              progress=report if progress else None))
        if saved is not None:
            results[-1].save(saved)
    return results


def forget_attack_results(actors, env: str, bounds: list[float] | None, settings, *,
                          resume_dir: Path | None | str = "default") -> None:
    """Remove what ``attack_results`` saved for these attacks (once they are stored)."""
    for _, saved in _saved_bounds(actors, env, bounds, settings, resume_dir):
        if saved is not None:
            shutil.rmtree(saved, ignore_errors=True)


def write_attack(results: list, policy: int, env: str, *, out_dir: Path, label: str
                 ) -> tuple[pd.DataFrame, dict[str, float]]:
    """Policy ``policy``'s part of ``results`` (``attack_results``): ``attack.csv`` (per
    bound and condition), ``attack_episodes.csv``, ``attack_training.csv``, a figure, and
    its ``eval/attack/b<bound>/...`` metrics."""
    def own(frame: pd.DataFrame) -> pd.DataFrame:
        return frame[frame.policy == policy].drop(columns="policy")

    table = own(attack_table(results)).rename(columns={"std_episodes": "std"})
    table = table.reset_index(drop=True)
    episodes = pd.concat([own(r.episodes).assign(bound=r.bound) for r in results])
    training = pd.concat([own(r.train_curve).assign(bound=r.bound) for r in results])
    for stem, frame in zip(OUTPUT_TABLES, (table, episodes, training)):
        frame.to_csv(out_dir / f"{stem}.csv", index=False)
    plots.save(plots.attack_bars(table, env, title=f"{getattr(env, 'name', env)} / {label}: trained attacker"),
               out_dir / "attack")
    metrics = {}
    for _, row in table.iterrows():
        key = f"eval/attack/b{row.bound:g}"
        metrics[f"{key}/{row.condition}_cost"] = float(row["mean"])
        if row.condition != "nominal":
            metrics[f"{key}/{row.condition}_rise"] = float(row["rise"])
    return table, metrics


def run_attack(actor, env: str, bounds: list[float] | None, settings, *, out_dir: Path,
               label: str, progress: bool, forget: bool = True
               ) -> tuple[pd.DataFrame, dict[str, float]]:
    """The attack protocol on one user actor (``attack_results`` + ``write_attack``);
    ``forget=False`` keeps the saved bounds for a caller that stores the files elsewhere
    (it calls ``forget_attack_results`` once they are there)."""
    results = attack_results(actor, env, bounds, settings, progress=progress)
    out = write_attack(results, 0, env, out_dir=out_dir, label=label)
    if forget:
        forget_attack_results(actor, env, bounds, settings)
    return out


def evaluate_policy(actor, env: str, *, protocols: Sequence[str] = PAPER_PROTOCOLS,
                    episodes: int | None = None, seed: int = 0, num_envs: int | None = None,
                    out_dir: str | Path, progress: bool = True, label: str = "policy",
                    attack: Mapping | None = None, forget_attack: bool = True):
    """Run ``protocols``, write tables and figures into ``out_dir``; return (results, metrics).

    ``attack``: the attack protocol's settings (``conf/evaluate.yaml``'s ``attack`` node);
    ``forget_attack``: see ``run_attack``'s ``forget``."""
    for p in protocols:
        if p not in RUN_PROTOCOLS:
            raise bad_value("protocols", list(protocols),
                            f"a list drawn from {list(RUN_PROTOCOLS)}")
    if "attack" in protocols:
        parsed = attack_settings(attack, seed)  # a bad attack setting fails before any work
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results, metrics = {}, {}
    for protocol in protocols:
        if protocol == "attack":
            results[protocol], m = run_attack(actor, env, *parsed, out_dir=out_dir,
                                              label=label, progress=progress,
                                              forget=forget_attack)
            metrics.update(m)
            continue
        result = evaluate(actor, env, protocol, episodes=episodes, seed=seed,
                          num_envs=num_envs, progress=progress)
        results[protocol] = result
        result.to_csv(out_dir / f"{protocol}.csv", index=False)
        episode_frame(result).to_csv(out_dir / f"{protocol}_episodes.csv", index=False)
        if protocol == "disturbance":
            name = getattr(env, "name", env)
            fig = plots.disturbance_bars({label: result}, name,
                                         title=f"{name} / {label}: constant force per episode")
        else:
            fig = plots.mismatch_heatmaps({label: result}, getattr(env, "name", env))
        plots.save(fig, out_dir / protocol)
        metrics.update(summary_metrics(result, env, protocol))
    return results, metrics


def run_env(env_cfg: Mapping):
    """The task a run's protocols play: its name where the name is a task of ``conf/env``,
    else the task its stored config defines (``env=mujoco env.id=...``)."""
    name = env_cfg["name"]
    return name if name in TASKS else task_from_config(env_cfg)


def protocol_body_notes(env_cfg: Mapping) -> list[str]:
    """What differs between a run's training env and the protocols (SPEC §4: the task's own
    disturbed body and arm joints, whatever the run trained against)."""
    if env_cfg["name"] not in TASKS:
        return []  # the run's own definition is what the protocols play
    task = TASKS[env_cfg["name"]]
    notes = []
    body = env_cfg.get("body")
    if body is not None and body != task.body:
        notes.append(f"trained with env.body={body!r}; the protocols push {task.body!r} "
                     "(SPEC §4)")
    joints = env_cfg.get("arm_joints")
    if joints is not None and tuple(joints) != task.arm_joints:
        notes.append(f"trained with env.arm_joints={list(joints)}; the mismatch protocol "
                     f"scales the damping of {list(task.arm_joints)} (SPEC §4)")
    return notes


def evaluate_tracked_run(actor, meta: dict, *, uri: str | None, out_dir: str | Path,
                         **kwargs):
    """Evaluate and log tables, figures and ``eval/...`` metrics into the training run."""
    cfg = meta["config"]
    label = f"{cfg['algo']['name']} seed {cfg['seed']}"
    env = run_env(cfg["env"])
    for note in protocol_body_notes(cfg["env"]):
        print(f"note: {label}: {note}", file=sys.stderr)
    results, metrics = evaluate_policy(actor, env, out_dir=out_dir, label=label,
                                       forget_attack=False, **kwargs)

    def forget_attack():  # the attack's saved bounds, once its files are where they stay
        if "attack" in results:
            forget_attack_results(actor, env, *attack_settings(kwargs.get("attack"),
                                                               kwargs.get("seed", 0)))
    client = open_store(tracking_uri(uri))
    run_id = meta["run_id"]
    try:
        client.get_run(run_id)
    except Exception:
        forget_attack()
        return results, metrics, None  # not in this store: local outputs only
    now = int(time.time() * 1000)
    step = int(meta["counters"]["step"])
    batch = [Metric(k, v, now, step) for k, v in metrics.items()]
    for i in range(0, len(batch), 1000):
        retry(client.log_batch, run_id, metrics=batch[i:i + 1000])
    retry(client.log_artifacts, run_id, str(out_dir), "eval")
    forget_attack()
    # what was evaluated, so a study can tell a full paper evaluation from a quick look; an
    # attack alone adds to the protocols already evaluated and leaves their episode count
    before = retry(client.get_run, run_id).data.tags.get("eval_protocols")
    protocols = sorted(set(results) | (set(before.split(",")) if before else set()))
    retry(client.set_tag, run_id, "eval_protocols", ",".join(protocols))
    if set(results) - {"attack"}:
        retry(client.set_tag, run_id, "eval_episodes", str(kwargs.get("episodes") or "paper"))
    retry(client.set_tag, run_id, "evaluated", "true")
    return results, metrics, run_id
