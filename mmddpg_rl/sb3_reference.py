"""Stable-Baselines3's DDPG and TD3 as the reference for a bundle's own DDPG and TD3 runs
(issue 31 item 1): is our DDPG (TD3) as good as SB3's at the same budget and settings?

For each bundled DDPG or TD3 run, SB3 trains the same algorithm with **that run's stored
settings** (its ``run.json`` config: budget, learning starts, batch, buffer, learning rates,
τ, γ, hidden layers and their activations, OU noise, TD3's smoothing and delay) and the
same seed number, then plays its deterministic actor on SPEC §6's reference episodes (50
nominal episodes, reset seeds 10000 + i, ``evaluation.calibration_costs``), the episodes the
bundle's own run was played on at export (its ``calibration_episodes.parquet``). So the two
columns of the comparison differ only in the implementation (and the RNG streams a seed
number gives each).

What cannot be the same, and what we chose:

- SB3's actor and critics get the run's hidden sizes and activations (tanh in the actor,
  ReLU in the critics, paper Table II) through ``_TableIIPolicy``; SB3's defaults would give
  the actor ReLU. SB3 initialises layers its own way (PyTorch's default), as we do.
- SB3 gives every network one learning rate; ``_TableII`` sets the actor's to ``user_lr``
  and the critics' to ``critic_lr`` before each update, as ``bench/train_speed.py`` does.
- SB3 adds OU noise in its [-1, 1]-scaled action space, so σ is in units of the bound, as
  ours; TD3's target smoothing likewise.
- SB3 acts uniformly at random for ``learning_starts`` steps and updates once per env step
  after them, as our collector and loop do.
- SB3's critics see actions in its [-1, 1]-scaled space, ours in the env's units: the same
  for tasks whose bounds are ±1 (Hopper, HalfCheetah, Walker2d), a rescaled input for
  others (Pusher ±2, InvertedPendulum ±3).
- SB3's critic loss is the MSE summed over its critics, ours ½ MSE per critic: Adam makes
  the factor immaterial but for its ε.
- Seeds trained together (a study's batches) on a task whose episodes end early cut an
  episode wherever a checkpoint falls due (every 5,000 steps by default,
  ``trainer._loop``); SB3 never does: ~19 more episode ends in 100k steps.
- Only runs on nominal physics of a named task have a reference: a run trained with a
  gear, damping, mass or friction scale, or a task definition of its own, is refused
  (SB3 trains on the plain Gymnasium task, and the run's reference episodes were played
  on its named task).

A run is one process (``jobs`` at once); each finished run's episodes are appended to
``sb3_reference.csv`` at once, with the commit that trained it and a hash of what SB3 was
given (``settings``), so an interrupted reference, or one with a failed run, loses only the
runs in flight and is resumed by running it again, and a row whose run has since been
re-exported with other settings is refused, not compared. Each invocation that trained
runs adds its commit, command, versions and runs to ``sb3_reference.json``
(``read_provenance``). ``write_reference_report`` compares the two per (env,
algo): our mean over seeds minus SB3's with a 95 % Welch t-interval from the two samples
(``calibration.welch``); *within seed noise* when it holds 0.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import os
import multiprocessing as mp
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from .bundle import run_table
from .bundle_format import CALIBRATION, MAX_TABLE, read_bytes, read_manifest, scan_runs
from .bundle_write import bundle_lock
from .calibration import HIGHER, LOWER, WITHIN, welch
from .envs import USER_ACTION
from .envs.specs import task_from_config, task_spec
from .errors import ConfigError, bad_value
from .evaluation import calibration_costs
from .files import atomic_write_text
from .models import activation
from .plots import plt, save  # plots first: the Agg backend
from .provenance import dirty_fields, environment, git_state, public_command
from .report import ENV_ORDER, fmt_pm, ordered

ALGOS = ("ddpg", "td3")
CSV = "sb3_reference.csv"
PROVENANCE = "sb3_reference.json"  # who trained the CSV's rows: read_provenance
#: a comparison over one seed on each side has no spread and no interval
ONE_SEED = "one seed: no interval"
COLUMNS = ["env", "algo", "seed", "steps", "settings", "commit", "episode", "reset_seed",
           "discounted_cost"]
NOMINAL = ("gear_scale", "damping_scale", "mass_scale", "friction_scale")


# --------------------------------------------------------------------------- SB3 side
def sb3_settings(config: dict) -> dict:
    """What SB3 is given, from one of our run's stored config (``run.json``'s ``config``);
    a clear error for a run SB3 has no counterpart of."""
    a, env = config["algo"], config["env"]
    if a["name"] not in ALGOS:
        raise bad_value("algo", a["name"], f"one of {list(ALGOS)} (SB3's counterparts)")
    off = {k: env[k] for k in NOMINAL if env.get(k, 1.0) != 1.0}
    if off:
        raise bad_value("env", off, "a run trained on nominal physics (SB3 trains on the "
                        "plain task)")
    if task_from_config(env) != task_spec(env["name"]):
        raise bad_value("env", env["name"], "a run on its named task's own definition (its "
                        "reference episodes were played on that task)")
    td3 = a["name"] == "td3"
    return {
        "algo": a["name"], "total_steps": int(config["total_steps"]),
        "learning_starts": int(config["learning_starts"]), "batch_size": int(config["batch_size"]),
        "buffer_size": int(config["buffer_size"]), "gradient_steps": int(config["updates_per_step"]),
        "gamma": float(a["gamma"]), "tau": float(a["tau"]),
        "critic_lr": float(a["critic_lr"]), "user_lr": float(a["user_lr"]),
        "actor_hidden": list(a["actor_hidden"]), "critic_hidden": list(a["critic_hidden"]),
        "actor_activation": a["actor_activation"], "critic_activation": a["critic_activation"],
        "exploration": dict(a["exploration"]),
        "n_critics": 2 if td3 else 1, "policy_delay": int(a["policy_delay"]) if td3 else 1,
        "policy_noise": float(a["policy_noise"]) if td3 else 0.0,
        "noise_clip": float(a["noise_clip"]) if td3 else 0.0,
    }


def settings_hash(settings: dict) -> str:
    """12 hex digits naming what SB3 is given: a reference row is kept for its run only
    while the run's settings hash to it."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]


def _sb3_classes(settings: dict):
    """SB3's TD3 (DDPG is TD3 with one critic, no delay, no smoothing) with Table II's two
    learning rates and an actor activation of its own (SB3 shares one between the nets)."""
    from stable_baselines3 import TD3
    from stable_baselines3.common.utils import update_learning_rate
    from stable_baselines3.td3.policies import Actor, TD3Policy

    actor_act = activation(settings["actor_activation"])

    class _TableIIPolicy(TD3Policy):
        def make_actor(self, features_extractor=None) -> Actor:
            kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
            return Actor(**{**kwargs, "activation_fn": actor_act}).to(self.device)

    class _TableII(TD3):
        def _update_learning_rate(self, optimizers) -> None:
            update_learning_rate(self.critic.optimizer, settings["critic_lr"])
            update_learning_rate(self.actor.optimizer, settings["user_lr"])

    return _TableII, _TableIIPolicy


class _Scaled(nn.Module):
    """SB3's deterministic actor (tanh output in [-1, 1]) mapped to the action bounds, as
    SB3's ``predict(deterministic=True)`` does."""

    def __init__(self, actor: nn.Module, low: np.ndarray, high: np.ndarray):
        super().__init__()
        self.actor = actor
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        a = self.actor(observation.to(torch.float32))
        return self.low + (a + 1.0) * 0.5 * (self.high - self.low)


def sb3_model(settings: dict, genv: gym.Env, seed: int):
    """SB3's model for ``settings`` (``sb3_settings``) on the Gymnasium env ``genv``."""
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

    dim = genv.action_space.shape[0]
    ex = settings["exploration"]
    noise = OrnsteinUhlenbeckActionNoise(mean=np.zeros(dim), sigma=ex["sigma"] * np.ones(dim),
                                         theta=ex["theta"], dt=ex["dt"])
    algo_cls, policy_cls = _sb3_classes(settings)
    return algo_cls(
        policy_cls, genv, learning_rate=settings["critic_lr"], buffer_size=settings["buffer_size"],
        learning_starts=settings["learning_starts"], batch_size=settings["batch_size"],
        tau=settings["tau"], gamma=settings["gamma"], train_freq=1,
        gradient_steps=settings["gradient_steps"], action_noise=noise,
        policy_delay=settings["policy_delay"], target_policy_noise=settings["policy_noise"],
        target_noise_clip=settings["noise_clip"],
        policy_kwargs=dict(net_arch=dict(pi=settings["actor_hidden"], qf=settings["critic_hidden"]),
                           activation_fn=activation(settings["critic_activation"]),
                           n_critics=settings["n_critics"]),
        verbose=0, seed=int(seed), device="cpu")


def train_sb3(env: str, settings: dict, seed: int, commit: str = "") -> pd.DataFrame:
    """SB3 trained with ``settings`` on the named task ``env``, then played on the reference
    episodes: one row per episode (``COLUMNS``)."""
    torch.set_num_threads(1)
    task = task_spec(env)
    genv = gym.make(task.gym_id, max_episode_steps=task.max_episode_steps)
    model = sb3_model(settings, genv, seed)
    model.learn(total_timesteps=settings["total_steps"])
    space = genv.action_space
    genv.close()
    actor = _Scaled(copy.deepcopy(model.actor).eval(), space.low, space.high)
    policy = TensorDictModule(actor, in_keys=["observation"], out_keys=[USER_ACTION])
    costs = calibration_costs(policy, task, physics_threads=1)
    return costs.assign(env=task.name, algo=settings["algo"], seed=int(seed),
                        steps=settings["total_steps"], settings=settings_hash(settings),
                        commit=commit)[COLUMNS]


# --------------------------------------------------------------------------- the runs
def reference_runs(bundle: str | Path, envs=None, algos: Sequence[str] = ALGOS, seeds=None):
    """The bundle's DDPG and TD3 runs to give a reference (``None``: all), each with its
    own episodes on the reference set; a clear error when none is or one lacks them."""
    unknown = [a for a in algos if a not in ALGOS]
    if unknown or not algos:
        raise bad_value("algos", list(algos), f"a non-empty list of {list(ALGOS)}")
    runs = [r for r in scan_runs(bundle) if r.algo in algos
            and (envs is None or r.env in envs) and (seeds is None or r.seed in seeds)]
    if not runs:
        raise bad_value("bundle", str(bundle), f"a bundle with runs of envs={envs} "
                        f"algos={list(algos)} seeds={seeds}")
    for r in runs:
        if not r.has(CALIBRATION):
            raise ConfigError(f"{r.name}: no {CALIBRATION} (export writes it; "
                              "`recipes/bundle.py calibrate` adds it to an older bundle)")
    return runs


def read_reference(path: str | Path) -> pd.DataFrame:
    """The reference's rows; read as a bundle's files are (``bundle_format.read_bytes``: a
    plain file, no link followed, its size capped), since the claims check reads it too."""
    path = Path(path)
    if not os.path.lexists(path):
        return pd.DataFrame(columns=COLUMNS)
    frame = pd.read_csv(io.BytesIO(read_bytes(path, MAX_TABLE)),
                        dtype={"settings": str, "commit": str}, keep_default_na=False)
    if list(frame.columns) != COLUMNS:
        raise ConfigError(f"{path} refused: columns {list(frame.columns)}, not {COLUMNS}")
    return frame


def _append(path: Path, rows: pd.DataFrame) -> None:
    # two invocations on one bundle (two pieces of a sitting) may finish runs together:
    # the read, merge and write hold the bundle's lock (bundle_write.bundle_lock)
    with bundle_lock(path.parent):
        done = read_reference(path)
        both = pd.concat([done, rows], ignore_index=True) if len(done) else rows
        atomic_write_text(path, both.sort_values(["env", "algo", "seed", "episode"])
                          .to_csv(index=False, float_format="%.17g"))


def train_references(bundle: str | Path, *, envs=None, algos: Sequence[str] = ALGOS,
                     seeds=None, jobs: int = 1, say=print) -> list[str]:
    """SB3 for every selected bundled run without a reference yet in ``<bundle>/CSV``,
    ``jobs`` processes at once; the names of the runs it trained."""
    root = Path(bundle)
    runs = reference_runs(root, envs, algos, seeds)
    settings = {r.name: sb3_settings(r.info["config"]) for r in runs}
    done = read_reference(root / CSV)
    have = _kept(done, runs, settings)
    todo = [r for r in runs if r.name not in have]
    say(f"SB3 reference: {len(runs)} runs, {len(runs) - len(todo)} done, {len(todo)} to train")
    if not todo:
        return []
    # who trains is fixed at the start: a commit made while the runs train (a results
    # commit of the same sitting) is not theirs
    invocation = _invocation()
    commit = (invocation["commit"] or "")[:12]
    trained, failed, slot = [], [], None
    with ProcessPoolExecutor(max_workers=max(1, int(jobs)),
                             mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(train_sb3, r.env, settings[r.name], r.seed, commit): r
                   for r in todo}
        for f in as_completed(futures):
            r = futures[f]
            try:
                rows = f.result()
            except Exception as exc:  # the others go on; running it again retries this one
                failed.append(f"{r.name}: {type(exc).__name__}: {exc}")
                say(f"  SB3 {r.name}: FAILED ({type(exc).__name__}: {exc})")
                continue
            _append(root / CSV, rows)
            trained.append(r.name)
            # recorded with its rows, so an invocation stopped midway still names its runs
            slot = _write_provenance(root, {**invocation, "trained": sorted(trained)}, slot)
            say(f"  SB3 {r.name}: {rows['discounted_cost'].mean():.3f} "
                f"(mean of {len(rows)} reference episodes)")
    if failed:
        raise RuntimeError(f"{len(failed)} SB3 runs failed (the others are kept): {failed}")
    return trained


def _kept(done: pd.DataFrame, runs, settings: dict) -> set[str]:
    """The runs of ``runs`` whose reference rows in ``done`` were trained with their
    current settings; a row for one of them with other settings is refused."""
    kept = set()
    for r in runs:
        rows = done[(done["env"] == r.env) & (done["algo"] == r.algo)
                    & (done["seed"].astype(int) == r.seed)]
        if not len(rows):
            continue
        if set(rows["settings"]) != {settings_hash(settings[r.name])}:
            raise ConfigError(f"{CSV} has rows for {r.name} trained with other settings than "
                              "the bundled run's (re-exported since?): remove them to train "
                              "its reference again")
        kept.add(r.name)
    return kept


def read_provenance(root: str | Path) -> dict:
    """``sb3_reference.json``: the study and every invocation that trained reference runs
    into the bundle (``invocations``: commit, dirty, command, versions, the runs it
    trained), oldest first; an older file, which held one invocation, reads as a list of it."""
    path = Path(root) / PROVENANCE
    if not path.exists():
        return {"study": None, "invocations": []}
    info = json.loads(path.read_text())
    if "invocations" in info:
        return info
    study = info.pop("study", None)
    return {"study": study, "invocations": [info]}


def _invocation() -> dict:
    """This invocation's entry in ``sb3_reference.json``, less the runs it trained."""
    import stable_baselines3

    head, changed = git_state()
    return {"commit": head, **dirty_fields(changed), "command": public_command(),
            "versions": {**environment(), "stable_baselines3": stable_baselines3.__version__}}


def _write_provenance(root: Path, this: dict, slot: int | None = None) -> int:
    """Appends ``this`` invocation (``slot`` None) or rewrites it in its ``slot``, which is
    returned: the list only grows, so another invocation appending meanwhile keeps it."""
    # the CSV keeps every invocation's rows, so the file keeps every invocation's command;
    # two invocations side by side may write together: the read and write hold the lock
    with bundle_lock(root):
        info = read_provenance(root)
        info["study"] = read_manifest(root).get("study")
        if slot is None:
            info["invocations"].append(this)
            slot = len(info["invocations"]) - 1
        else:
            info["invocations"][slot] = this
        atomic_write_text(root / PROVENANCE, json.dumps(info, indent=1) + "\n")
    return slot


# --------------------------------------------------------------------------- report
def reference_table(bundle: str | Path, sb3: pd.DataFrame | None = None) -> pd.DataFrame:
    """Per (env, algo, seed): ``ours`` and ``sb3`` mean cost on the reference episodes, for
    the runs with both; ``sb3``: the bundle's CSV already read (``read_reference``)."""
    root = Path(bundle)
    sb3 = read_reference(root / CSV) if sb3 is None else sb3
    if not len(sb3):
        raise ConfigError(f"{root / CSV}: no SB3 reference yet (run the train step first)")
    runs = reference_runs(root)
    _kept(sb3, runs, {r.name: sb3_settings(r.info["config"]) for r in runs})
    theirs = sb3.groupby(["env", "algo", "seed"], as_index=False)["discounted_cost"].mean()
    ours = [float(run_table(root, e, a, s, CALIBRATION)["discounted_cost"].mean())
            for e, a, s in zip(theirs["env"], theirs["algo"], theirs["seed"])]
    return theirs.rename(columns={"discounted_cost": "sb3"}).assign(ours=ours)


def compare_reference(table: pd.DataFrame) -> pd.DataFrame:
    """Per (env, algo): seeds, both means and stds, ours − SB3 [95 % Welch CI], relation."""
    rows = []
    for env in ordered(table["env"].unique(), ENV_ORDER):
        for algo in [a for a in ALGOS if a in set(table.loc[table["env"] == env, "algo"])]:
            g = table[(table["env"] == env) & (table["algo"] == algo)]
            row = {"env": env, "algo": algo, "seeds": len(g)}
            for side in ("ours", "sb3"):
                row[f"{side}_mean"] = g[side].mean()
                row[f"{side}_std"] = g[side].std(ddof=1) if len(g) > 1 else np.nan
            if len(g) > 1:
                d, lo, hi = _difference(row, len(g))
                row.update(diff=d, diff_low=lo, diff_high=hi,
                           relation=HIGHER if lo > 0 else LOWER if hi < 0 else WITHIN)
            rows.append(row)
    return pd.DataFrame(rows)


def _difference(row: dict, n: int) -> tuple[float, float, float]:
    """Ours − SB3 and its Welch interval; exact where neither side varies over seeds (a
    solved task can give every seed the same cost, and Welch's degrees of freedom 0/0)."""
    d = row["ours_mean"] - row["sb3_mean"]
    if row["ours_std"] == row["sb3_std"] == 0:
        return d, d, d
    return welch(row["ours_mean"], row["ours_std"], n, row["sb3_mean"], row["sb3_std"], n)


def _figure(table: pd.DataFrame, env: str):
    t = table[table["env"] == env]
    algos = [a for a in ALGOS if a in set(t["algo"])]
    fig, ax = plt.subplots(figsize=(5, 4))
    for i, algo in enumerate(algos):
        g = t[t["algo"] == algo]
        for j, (side, color) in enumerate((("ours", "C0"), ("sb3", "C3"))):
            x = i + (j - 0.5) * 0.3
            ax.scatter(np.full(len(g), x), g[side], s=14, color=color, alpha=0.6,
                       label=("ours (mmddpg_rl)" if side == "ours" else "SB3") if i == 0 else None)
            ax.errorbar([x], [g[side].mean()], yerr=[g[side].std(ddof=1) if len(g) > 1 else 0],
                        fmt="_", color=color, capsize=6, markersize=18)
    ax.set_xticks(range(len(algos)), [a.upper() for a in algos])
    ax.set_ylabel("discounted cost, 50 reference episodes (lower is better)")
    ax.set_title(f"{env}: ours vs SB3 at equal budget and settings")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def reference_markdown(table: pd.DataFrame) -> str:
    summary = compare_reference(table)
    lines = ["# Our DDPG and TD3 against Stable-Baselines3's at equal budget and settings", "",
             "Each bundled run's final user actor and SB3's (trained by `recipes/sb3_reference.py`"
             " with the run's own settings and seed number, `mmddpg_rl/sb3_reference.py`) on the"
             " same 50 nominal reference episodes (reset seeds 10000 + i, SPEC §6), discounted"
             " cost (lower is better). Difference: our mean over seeds minus SB3's, 95 % Welch "
             "t-interval; *within seed noise* when it holds 0. Per-seed values: "
             "`sb3_reference.csv` (SB3's episodes) and each run's `calibration_episodes.parquet`"
             " (ours).", "",
             "| env | algo | seeds | ours: mean ± std | SB3: mean ± std | ours − SB3 [95 % CI] "
             "| relation |", "|---|---|---|---|---|---|---|"]
    for r in summary.itertuples():
        diff = (f"{r.diff:+.2f} [{r.diff_low:+.2f}, {r.diff_high:+.2f}]"
                if not pd.isna(getattr(r, "diff", np.nan)) else "")
        # one seed has no spread and no interval: say so instead of printing "± nan"
        relation = getattr(r, "relation", "") if diff else ONE_SEED
        lines.append(f"| {r.env} | {r.algo} | {r.seeds} | {fmt_pm(r.ours_mean, r.ours_std)} "
                     f"| {fmt_pm(r.sb3_mean, r.sb3_std)} | {diff} | {relation} |")
    return "\n".join(lines) + "\n"


def write_reference_report(bundle: str | Path, output: str | Path | None = None) -> list[Path]:
    """``sb3_reference.md`` and a figure per env (PNG, SVG) beside the bundle's runs, or in
    ``output`` (the published files' regeneration test writes them elsewhere to compare)."""
    root = Path(bundle)
    out = Path(output) if output is not None else root
    out.mkdir(parents=True, exist_ok=True)
    table = reference_table(root)
    files = [out / "sb3_reference.md"]
    atomic_write_text(files[0], reference_markdown(table))
    for env in ordered(table["env"].unique(), ENV_ORDER):
        files += [Path(p) for p in save(_figure(table, env), out / f"sb3_reference_{env}")]
    return files


__all__ = ["ALGOS", "compare_reference", "read_provenance", "reference_runs", "reference_table", "sb3_model",
           "sb3_settings", "settings_hash", "train_references", "train_sb3",
           "write_reference_report"]
