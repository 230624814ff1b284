"""Replaying published episodes, and re-evaluating a bundle's tables under this install.

A results bundle (``docs/bundle.md``) holds every evaluation episode's discounted cost and
the user actor that played it. Every episode is a pure function of (policy, protocol,
evaluation seed, episode index) and of the installed physics and torch (the seeding scheme:
``mmddpg_rl.evaluation.sampling``), so an episode can be played again from the published
actor alone and compared with the published cost. ``replay`` does that for chosen rows of a
run's per-episode tables; ``audit`` samples every run; ``reevaluate`` plays whole protocols
again and writes their tables into the bundle in its own format (for tables made under
another install than the lock's: issue 32).

What each protocol's episode is rebuilt from (never from the bundle's own columns, which
are only checked against it):

- ``disturbance`` / ``mismatch``: ``plan_episodes(env, protocol, episodes, seed=0)`` (the
  training's end-of-run evaluation seed), the row with the same configuration and episode
  index: its reset seed, force and mismatch scales, played by ``LockstepRunner`` as
  ``evaluate`` plays it (policy forwards in fixed blocks, so alone it gives the numbers it
  gave among hundreds of episodes);
- ``calibration``: nominal, no force, the published reset seed ``10000 + i`` (SPEC §6);
- ``attack``: the ``nominal`` and ``random`` conditions (the attack protocol's evaluation
  seed and per-step uniform forces of each episode's own generator), played with the
  attack protocol's own stacked forward over a block of the size the protocol used (CPU
  matrix products round differently for different row counts). The ``attacker``
  condition is not replayable: the trained attackers are not published (only their
  training curves), and training one again costs 20,000 steps per bound and seed.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from . import bundle as bundle_io
from . import report
from .bundle_format import REEVALUATED
from .bundle_write import METRIC_PARQUET, PARQUET
from .envs import task_spec
from .errors import bad_value
from .evaluation import (GAMMA, LockstepRunner, discounted_cost, episode_draws, episode_frame,
                         evaluate, plan_episodes)
from .evaluation.attack import EVAL_ROWS, _actor_net, _Stack
from .evaluation.physics import BatchedMujoco
from .evaluation.rollout import policy_mode
from .evaluation.sampling import episode_rng
from .files import atomic_path, atomic_write_text
from .provenance import environment, git_commit
from .run_evaluation import summary_metrics
from .run_tags import ATTACK_TAG, ATTACKED_TOGETHER_TAG

#: What a replay can play: the paper's protocols, SPEC §6's reference episodes, and the
#: attack protocol's conditions without a trained attacker.
REPLAY_PROTOCOLS = ("disturbance", "mismatch", "calibration", "attack")
REPLAYABLE_CONDITIONS = ("nominal", "random")
#: The training's end-of-run evaluation seed (``trainer._evaluate_at_end``) and the attack
#: protocol's (``run_evaluation.attack_settings(..., seed=0)``): every published table's.
EVAL_SEED = 0


def _table(protocol: str) -> str:
    return {"calibration": bundle_io.CALIBRATION}.get(protocol, f"{protocol}_episodes.parquet")


def published(bundle: str | Path, env: str, algo: str, seed: int, protocol: str) -> pd.DataFrame:
    """The run's published per-episode table of ``protocol`` (as the bundle holds it)."""
    if protocol not in REPLAY_PROTOCOLS:
        raise bad_value("protocol", protocol, f"one of {list(REPLAY_PROTOCOLS)}")
    path = bundle_io.run_dir(Path(bundle), env, algo, seed) / _table(protocol)
    if not path.exists():
        raise bad_value("protocol", protocol, f"a table that {env}/{algo}/seed{seed} of "
                        f"{bundle} has (no {path.name})")
    return bundle_io.checked_table(path, env)  # read as a stranger's file (bundle_format)


def replay(bundle: str | Path, env: str, algo: str, seed: int, protocol: str,
           rows: Sequence[int]) -> pd.DataFrame:
    """Play rows ``rows`` (positions in the run's published per-episode table of
    ``protocol``) again from the run's published user actor.

    Returns those rows of the published table with ``replayed``: the discounted cost just
    played (the published one is ``discounted_cost``, or ``cost`` for attack rows). Raises
    when a row's published reset seed, force or scales are not the ones the seeding scheme
    gives (then the table is not this protocol's), or an attack row is of the ``attacker``
    condition.
    """
    table = published(bundle, env, algo, seed, protocol)
    rows = np.asarray(rows, dtype=np.int64)
    if rows.ndim != 1 or not len(rows) or rows.min() < 0 or rows.max() >= len(table):
        raise bad_value("rows", rows.tolist(), f"row positions in [0, {len(table)}) of "
                        f"{env}/{algo}/seed{seed}'s {_table(protocol)}")
    actor, info = bundle_io.load_user_actor(bundle, env, algo, seed)
    task = task_spec(env)
    picked = table.iloc[rows].reset_index(drop=True)
    if protocol in ("disturbance", "mismatch"):
        costs = _replay_protocol(actor, task, env, protocol, table, picked)
    elif protocol == "calibration":
        seeds = picked["reset_seed"].to_numpy(np.int64)
        with LockstepRunner(task, len(seeds), adversary_force=False,
                            physics_threads=1) as runner, policy_mode(actor, 1):
            costs = discounted_cost(runner.run(actor, seeds), GAMMA)
    else:
        costs = _replay_attack(actor, task, info, table, picked)
    picked["replayed"] = costs
    return picked


def _replay_protocol(actor, task, env: str, protocol: str, table: pd.DataFrame,
                     picked: pd.DataFrame) -> np.ndarray:
    episodes = int(table["episode"].max()) + 1
    plan = plan_episodes(env, protocol, episodes=episodes, seed=EVAL_SEED)
    plan = plan.set_index(["config", "episode"]).loc[
        list(zip(picked["config"], picked["episode"]))].reset_index()
    force_cols = [c for c in ("force_x", "force_y", "force_z")[:task.force_dim]]
    check = ["reset_seed", "gear_scale", "damping_scale", *force_cols]
    for col in check:
        if col in picked and not np.array_equal(plan[col].to_numpy(), picked[col].to_numpy()):
            raise bad_value(f"{protocol}_episodes.parquet:{col}", picked[col].tolist()[:3],
                            f"the seeding scheme's values ({plan[col].tolist()[:3]}...)")
    disturbed = protocol == "disturbance"
    with LockstepRunner(task, len(plan), adversary_force=disturbed,
                        physics_threads=1) as runner, policy_mode(actor, 1):
        costs = runner.run(actor, plan["reset_seed"].to_numpy(),
                           plan[force_cols].to_numpy() if disturbed else None,
                           plan["gear_scale"].to_numpy(), plan["damping_scale"].to_numpy())
    return discounted_cost(costs, GAMMA)


def _attack_setting(tag: str | None, key: str, default: int) -> int:
    """One integer of the run's ``eval_attack`` tag (``"... episodes=100 ...; results x"``)."""
    for word in (tag or "").split(";")[0].split():
        k, _, v = word.partition("=")
        if k == key:
            return int(v)
    return default


def _replay_attack(actor, task, info: dict, table: pd.DataFrame,
                   picked: pd.DataFrame) -> np.ndarray:
    # the attack protocol's own forward (stacked weights under vmap), not the protocols':
    # its numbers are the published ones only through the same matrix products
    bad = sorted(set(picked["condition"]) - set(REPLAYABLE_CONDITIONS))
    if bad:
        raise bad_value("rows", f"<rows of condition {bad}>",
                        f"attack rows of the conditions {list(REPLAYABLE_CONDITIONS)} (the "
                        "trained attackers are not published)")
    episodes = _attack_setting(info["tags"].get(ATTACK_TAG), "episodes", 100)
    together = len((info["tags"].get(ATTACKED_TOGETHER_TAG) or "x").split(","))
    chunk = max(1, min(episodes, EVAL_ROWS // together))  # the block the protocol played
    reset_seeds = episode_draws(EVAL_SEED, episodes)[0]
    if not np.array_equal(reset_seeds[picked["episode"].to_numpy()], picked["reset_seed"]):
        raise bad_value("attack_episodes.parquet:reset_seed", picked["reset_seed"].tolist()[:3],
                        "the attack protocol's reset seeds")
    stack = _Stack([_actor_net(actor)])
    T, d = task.max_episode_steps, task.force_dim
    eps = picked["episode"].to_numpy(np.int64)
    n = len(eps)
    random = picked["condition"].to_numpy() == "random"
    forces = np.zeros((n, T, d))
    for j in np.flatnonzero(random):
        bound = float(picked["bound"].iloc[j])
        forces[j] = episode_rng(EVAL_SEED, int(eps[j])).uniform(-bound, bound, (T, d))
    # each episode's row sits where it sat in its chunk's block (the last chunk narrower):
    # a matrix product's rows are computed in tiles, and a row in the tail tile rounds
    # differently from one in a full tile
    start = (eps // chunk) * chunk
    width = np.minimum(chunk, episodes - start)
    position = eps - start
    slot, seen = np.zeros(n, np.int64), {}  # two rows at one position go to two blocks
    for j in range(n):
        key = (int(width[j]), int(position[j]))
        slot[j] = seen.get(key, 0)
        seen[key] = slot[j] + 1
    blocks = sorted({(int(width[j]), int(slot[j])) for j in range(n)})
    physics = BatchedMujoco(task, n, nthread=1)
    obs = physics.reset(reset_seeds[eps], None, np.ones(n), np.ones(n))
    costs = np.empty((n, T))
    u = None
    with torch.no_grad():
        for t in range(T):
            physics.set_forces(forces[:, t])
            o = torch.from_numpy(obs.astype(np.float32))
            for w, k in blocks:
                sel = np.flatnonzero((width == w) & (slot == k))
                block = o.new_zeros(1, int(w), o.shape[1])
                block[0, position[sel]] = o[sel]
                act = stack(stack.params, block)[0, position[sel]].numpy()
                if u is None:
                    u = np.empty((n, act.shape[1]), np.float32)
                u[sel] = act
            obs, costs[:, t] = physics.step(u)
    return discounted_cost(costs, GAMMA)


def _cost_column(protocol: str) -> str:
    return "cost" if protocol == "attack" else "discounted_cost"


def audit(bundle: str | Path, *, per_table: int = 8, rng_seed: int = 0,
          protocols: Sequence[str] = REPLAY_PROTOCOLS, envs: Sequence[str] | None = None
          ) -> pd.DataFrame:
    """``per_table`` random rows of every run's per-episode table of each of ``protocols``
    played again (``replay``; attack rows of the replayable conditions only). One row per
    (env, algo, seed, protocol): ``rows`` played, ``differ`` (how many by more than 1e-6)
    and ``max_abs_diff``."""
    rng = np.random.default_rng(rng_seed)
    out = []
    for r in bundle_io.read_runs(bundle):
        if envs is not None and r["env"] not in envs:
            continue
        for protocol in protocols:
            try:
                table = published(bundle, r["env"], r["algo"], r["seed"], protocol)
            except ValueError:  # a run without this table (never attacked)
                continue
            pool = np.arange(len(table))
            if protocol == "attack":
                pool = pool[table["condition"].isin(REPLAYABLE_CONDITIONS).to_numpy()]
            rows = np.sort(rng.choice(pool, size=min(per_table, len(pool)), replace=False))
            got = replay(bundle, r["env"], r["algo"], r["seed"], protocol, rows)
            diff = np.abs(got["replayed"] - got[_cost_column(protocol)]).to_numpy()
            out.append({"env": r["env"], "algo": r["algo"], "seed": r["seed"],
                        "protocol": protocol, "rows": len(rows),
                        "differ": int((diff > 1e-6).sum()), "max_abs_diff": float(diff.max())})
    return pd.DataFrame(out)


def _write_table(frame: pd.DataFrame, path: Path, tmp_dir: Path) -> None:
    """As export writes a run's table: through the CSV the training run stores, read back
    exactly, to zstd parquet; swapped in whole."""
    csv = tmp_dir / f"{path.stem}.csv"
    frame.to_csv(csv, index=False)
    with atomic_path(path) as tmp:
        report.read_table(csv).to_parquet(tmp, **PARQUET)


def reevaluate(bundle: str | Path, env: str, protocols: Sequence[str], *,
               algos: Sequence[str] | None = None, seeds: Sequence[int] | None = None,
               progress: bool = False) -> dict:
    """Play ``protocols`` (``disturbance`` / ``mismatch``) of the selected runs of ``env``
    again, whole, from their published user actors, under this install, and write the
    results into the bundle as an evaluation in the store would be exported: the run's
    ``<protocol>.parquet`` and ``<protocol>_episodes.parquet``, and its ``eval/<protocol>/...``
    metrics appended to ``metrics.parquet`` (at the run's final step, stamped now) where
    they changed. Records what it did and under which versions in the bundle's
    ``reevaluated.json`` and returns that record's entry: per protocol, the runs played,
    the episodes whose cost moved by more than 1e-6 and the largest move."""
    root = Path(bundle)
    study = bundle_io.read_manifest(root)["study"]
    for p in protocols:
        if p not in ("disturbance", "mismatch"):
            raise bad_value("protocols", list(protocols), "a list drawn from "
                            "['disturbance', 'mismatch']")
    runs = [r for r in bundle_io.read_runs(root) if r["env"] == env
            and (algos is None or r["algo"] in algos) and (seeds is None or r["seed"] in seeds)]
    if not runs:
        raise bad_value("env", env, f"an env with runs in {root} (algos={algos}, seeds={seeds})")
    commit = git_commit()
    changes = {p: {"runs": [], "episodes": 0, "episodes_moved": 0, "max_abs_move": 0.0}
               for p in protocols}
    for r in runs:
        _reevaluate_run(root, r, protocols, changes, progress)
    entry = _reevaluated_entry(bundle, env, protocols, changes, commit)
    _record_reevaluation(root, entry)
    bundle_io.write_manifest(root, study)
    return entry


def _reevaluate_run(root: Path, r: dict, protocols: Sequence[str], changes: dict,
                    progress: bool) -> None:
    """One run's ``protocols`` played again: its tables rewritten, its changed metrics
    appended, how far its episodes moved added to ``changes``."""
    env = r["env"]
    name = f"{r['env']}/{r['algo']}/seed{r['seed']}"
    d = bundle_io.run_dir(root, r["env"], r["algo"], r["seed"])
    actor, info = bundle_io.load_user_actor(root, r["env"], r["algo"], r["seed"])
    new_metrics = {}
    with tempfile.TemporaryDirectory() as tmp:
        for protocol in protocols:
            old = bundle_io.checked_table(d / f"{protocol}_episodes.parquet", env)
            t0 = time.time()
            result, frame, move = _play_again(actor, env, protocol, old)
            moved = _count_moves(changes[protocol], name, move)
            _write_table(result, d / f"{protocol}.parquet", Path(tmp))
            _write_table(frame, d / f"{protocol}_episodes.parquet", Path(tmp))
            new_metrics.update(summary_metrics(result, env, protocol))
            if progress:
                print(f"{name} {protocol}: {moved}/{len(move)} episodes "
                      f"moved, at most {move.max():.3g} ({time.time() - t0:.0f} s)",
                      flush=True)
    _append_metrics(d / bundle_io.METRICS, new_metrics, int(info["counters"]["step"]))


def _play_again(actor, env: str, protocol: str, old: pd.DataFrame):
    """The protocol evaluated again with as many episodes as ``old`` (the published
    per-episode table) has: the table, its per-episode frame and each episode's move."""
    episodes = int(old["episode"].max()) + 1
    result = evaluate(actor, env, protocol, episodes=episodes, seed=EVAL_SEED,
                      progress=False, physics_threads=1)
    frame = episode_frame(result)
    move = np.abs(frame["discounted_cost"].to_numpy() - old["discounted_cost"].to_numpy())
    return result, frame, move


def _count_moves(change: dict, name: str, move: np.ndarray) -> int:
    """Add one run's moves to ``change``; how many of its episodes moved."""
    moved = int((move > 1e-6).sum())
    change["runs"].append(name)
    change["episodes"] += len(move)
    change["episodes_moved"] += moved
    change["max_abs_move"] = max(change["max_abs_move"], float(move.max()))
    return moved


def _reevaluated_entry(bundle: str | Path, env: str, protocols: Sequence[str], changes: dict,
                       commit: tuple) -> dict:
    """The ``reevaluated.json`` entry: why, under which commit and versions, by which
    command, and what moved."""
    head, dirty = commit
    return {"env": env, "protocols": list(protocols), "why": (
        "the tables were made under another install than the lock's "
        "(requirements/lock.txt); played again from the published user actors, "
        "evaluation only"),
        "commit": head or "unknown", "dirty": bool(dirty), "versions": environment(),
        "command": f"python -m mmddpg_rl.replay reevaluate bundle="
                   f"{bundle if not Path(bundle).is_absolute() else '<bundle>'} env={env} "
                   f"protocols={','.join(protocols)}",
        "changes": changes}


def _record_reevaluation(root: Path, entry: dict) -> None:
    """``entry`` into the bundle's ``reevaluated.json``, in place of an earlier entry of the
    same env and protocols."""
    record_path = root / REEVALUATED
    record = (bundle_io.read_json(record_path) if os.path.lexists(record_path)
              else {"entries": []})
    record["entries"] = [e for e in record["entries"]
                         if not (e["env"] == entry["env"]
                                 and e["protocols"] == entry["protocols"])] + [entry]
    atomic_write_text(record_path, json.dumps(record, indent=1, sort_keys=True) + "\n")


def _append_metrics(path: Path, metrics: dict[str, float], step: int) -> None:
    """The new ``eval/...`` values appended (a metric's history, as MLflow keeps it) where
    they differ from the run's latest value of that key."""
    m = bundle_io.checked_table(path, "")  # metrics.parquet: its columns need no env
    latest = m.sort_values(["key", "timestamp", "step"], kind="stable").groupby("key")["value"]
    latest = latest.last().to_dict()
    now = int(time.time() * 1000)
    add = {k: v for k, v in metrics.items() if latest.get(k) != v}
    if not add:
        return
    m = pd.concat([m, pd.DataFrame({"key": list(add), "step": step, "timestamp": now,
                                    "value": list(add.values())})], ignore_index=True)
    m = m.sort_values(["key", "step", "timestamp"], kind="stable").reset_index(drop=True)
    with atomic_path(path) as tmp:
        m.to_parquet(tmp, **METRIC_PARQUET)


def main(argv: Sequence[str]) -> str:
    """``python -m mmddpg_rl.replay audit|reevaluate bundle=DIR [env=E] [protocols=a,b]
    [per_table=N]``: the audit's table, or a re-evaluation's summary."""
    if not argv or argv[0] not in ("audit", "reevaluate"):
        raise bad_value("action", argv[0] if argv else None, "audit or reevaluate")
    args = dict(a.split("=", 1) for a in argv[1:])
    unknown = sorted(set(args) - {"bundle", "env", "protocols", "per_table", "algos"})
    if unknown:
        raise bad_value(unknown[0], args[unknown[0]], "one of bundle, env, protocols, "
                        "per_table, algos")
    bundle = Path(args.get("bundle", "results/paper"))
    if argv[0] == "audit":
        protocols = args.get("protocols", ",".join(REPLAY_PROTOCOLS)).split(",")
        envs = [args["env"]] if "env" in args else None
        table = audit(bundle, per_table=int(args.get("per_table", 8)), protocols=protocols,
                      envs=envs)
        by = table.groupby(["env", "protocol"]).agg(
            runs=("seed", "size"), rows=("rows", "sum"), differ=("differ", "sum"),
            max_abs_diff=("max_abs_diff", "max"))
        return by.to_string()
    algos = args["algos"].split(",") if "algos" in args else None
    entry = reevaluate(bundle, args["env"], args.get("protocols", "disturbance,mismatch")
                       .split(","), algos=algos, progress=True)
    return json.dumps(entry["changes"], indent=1)


if __name__ == "__main__":
    import sys

    from .errors import ConfigError

    try:
        print(main(sys.argv[1:]))
    except ConfigError as err:
        raise SystemExit(f"error: {err}") from None
