"""The robustness evaluation suite (SPEC §4): ``evaluate`` and the frames built around it."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..envs import TASKS, USER_ACTION, TaskSpec
from ..errors import bad_value
from .grids import (GAMMA, MODEL_SCALES, DEFAULT_EPISODES, CALIBRATION_EPISODES,
                    CALIBRATION_RESET_SEED, as_task, check_protocol, config_columns,
                    force_columns, protocol_grid)
from .rollout import discounted_cost, make_runner, policy_mode
from .sampling import check_seed, episode_draws, forces_from_draws

#: Default most episodes stepped in lockstep (one ``BatchedMujoco`` of this many
#: simulations). Measured on the 2-core machine: env steps/s rise with the width up to about
#: 256 (the per-step Python and forward overheads are shared by more episodes) and are flat,
#: within the noise, from 256 to 1024; building the engine costs ~5 ms at any width.
DEFAULT_NUM_ENVS = 256

#: One body's force columns (a task's own: ``grids.force_columns``)
FORCE_COLUMNS = ("force_x", "force_y", "force_z")


def _check_count(key: str, value, *, allow_none: bool) -> int | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        allowed = "an integer >= 1" + (" or None" if allow_none else "")
        raise bad_value(key, value, allowed)
    return int(value)


def _check_gamma(gamma) -> float:
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0.0 < gamma <= 1.0:
        raise bad_value("gamma", gamma, "a number in (0, 1]")
    return float(gamma)


def _check_policy(policy) -> None:
    what = f"<{type(policy).__name__}>"
    if not callable(policy):
        raise bad_value("policy", what, "a TensorDict module reading 'observation'")
    out_keys = getattr(policy, "out_keys", None)
    if out_keys is not None:
        keys = [tuple(k) if isinstance(k, (tuple, list)) else (k,) for k in out_keys]
        if USER_ACTION not in keys:
            raise bad_value(
                "policy", what, f"a module that writes {USER_ACTION!r}; it writes {list(out_keys)}"
            )
    in_keys = getattr(policy, "in_keys", None)
    if in_keys is not None and "observation" not in list(in_keys):
        raise bad_value(
            "policy", what, f"a module that reads 'observation'; it reads {list(in_keys)}"
        )


def plan_episodes(
    env: str, protocol: str, *, episodes: int | None = None, seed: int = 0
) -> pd.DataFrame:
    """Every episode ``evaluate`` plays, one row each, in evaluation order.

    Columns: the configuration's own columns, ``config`` (its index in ``protocol_grid``),
    ``episode`` (0-based within the configuration), ``reset_seed`` (the Gymnasium reset
    seed), ``force_x``, ``force_y`` [, ``force_z``] (the force in newtons, held constant for
    the whole episode; zero under mismatch), ``gear_scale`` and ``damping_scale``. A pure
    function of its arguments (see ``mmddpg_rl.evaluation.sampling`` for the scheme).
    """
    task = as_task(env)
    check_protocol(protocol)
    episodes = _check_count("episodes", episodes, allow_none=True) or DEFAULT_EPISODES[protocol]
    seed = check_seed(seed)
    grid = protocol_grid(task, protocol)
    cols = config_columns(task, protocol)
    reset_seeds, angles, normals = episode_draws(seed, episodes, task.force_dim)
    force_cols = force_columns(task)
    blocks = []
    for c, config in enumerate(grid):
        if protocol == "disturbance":
            forces = forces_from_draws(task, config, angles, normals)
        else:
            forces = np.zeros((episodes, task.force_dim))
        block = {k: np.full(episodes, config[k], np.float64) for k in cols}
        block["config"] = np.full(episodes, c, np.int64)
        block["episode"] = np.arange(episodes, dtype=np.int64)
        block["reset_seed"] = reset_seeds
        block.update({name: forces[:, j] for j, name in enumerate(force_cols)})
        for k in MODEL_SCALES[:2] if protocol != "mass_friction" else MODEL_SCALES:
            block.setdefault(k, np.ones(episodes))
        blocks.append(pd.DataFrame(block))
    return pd.concat(blocks, ignore_index=True)


def evaluate(
    policy,
    env: str,
    protocol: str,
    *,
    episodes: int | None = None,
    seed: int = 0,
    num_envs: int | None = None,
    progress: bool = True,
    gamma: float = GAMMA,
    torch_threads: int | None = 1,
    physics_threads: int | None = None,
) -> pd.DataFrame:
    """Score a deterministic user ``policy`` on every configuration of ``protocol``.

    Args:
        policy: a TensorDict module reading ``"observation"`` and writing
            ``("user", "action")``; run alone (no adversary, no exploration) in eval mode,
            under ``torch.no_grad()`` and the deterministic interaction type.
        env: ``"reacher"`` or ``"pusher"``.
        protocol: ``"disturbance"`` (a random force, drawn once per episode and held constant
            on the task's body) or ``"mismatch"`` (gear × arm-damping scales, no force).
        episodes: per configuration; ``None`` is the paper's count (``PAPER_EPISODES``:
            500 per disturbance configuration, 100 per mismatch cell).
        seed: evaluation seed (integer >= 0). Episode ``e`` of every configuration draws its
            reset seed and force from ``(seed, e)``; the numbers never depend on
            ``num_envs`` or ``physics_threads``, and a rerun gives the same numbers.
        num_envs: most episodes stepped in lockstep in one batched engine (default
            ``DEFAULT_NUM_ENVS`` = 256); the episodes of all configurations are chunked
            through it in plan order.
        progress: show a tqdm bar over configurations.
        gamma: discount of the score ``sum_k gamma^k c_{k+1}`` over the full episode.
        torch_threads: torch intra-op threads during the evaluation, restored after
            (``None`` keeps the current setting). One thread is the default because the
            forwards are small and multi-threaded ones stall badly on a busy machine.
        physics_threads: threads of MuJoCo's batch stepping the simulations (the calling
            thread included); ``None`` is the CPUs this process may use. The numbers do
            not depend on it. Pass 1 when evaluating several policies in parallel
            processes.

    Returns:
        One row per configuration (``protocol_grid`` order): the configuration's columns
        (``mean_magnitude``, ``std`` | ``std_x``, ``std_y``, ``std_z`` | ``gear_scale``,
        ``damping_scale``), then ``mean_cost``, ``std_cost`` (population std over episodes,
        ``ddof=0``) and ``episodes``. ``attrs`` holds ``env``, ``protocol``, ``seed``,
        ``gamma``, ``episodes``, ``config_columns`` and ``episode_costs``: one list per row
        of the discounted cost of each episode, in episode order (plain lists, so frames
        still concatenate). ``episode_frame(result)`` gives them in long format.
    """
    _check_policy(policy)  # every check before any work
    run = _Evaluation.checked(env, protocol, episodes=episodes, seed=seed, num_envs=num_envs,
                              torch_threads=torch_threads, physics_threads=physics_threads,
                              gamma=gamma)
    if not isinstance(progress, bool):
        raise bad_value("progress", progress, "True or False")
    return _scored(policy, run, progress)


@dataclass(frozen=True)
class _Evaluation:
    """``evaluate``'s arguments checked, the counts left ``None`` given their defaults."""

    task: TaskSpec
    protocol: str
    episodes: int  # per configuration
    seed: int
    num_envs: int
    torch_threads: int | None
    physics_threads: int | None
    gamma: float

    @classmethod
    def checked(cls, env, protocol: str, *, episodes, seed, num_envs, torch_threads,
                physics_threads, gamma) -> "_Evaluation":
        task = as_task(env)
        check_protocol(protocol)
        # checked in this order: the first bad argument is the one an error names
        return cls(task, protocol,
                   _check_count("episodes", episodes, allow_none=True)
                   or DEFAULT_EPISODES[protocol],
                   check_seed(seed),
                   _check_count("num_envs", num_envs, allow_none=True) or DEFAULT_NUM_ENVS,
                   _check_count("torch_threads", torch_threads, allow_none=True),
                   _check_count("physics_threads", physics_threads, allow_none=True),
                   _check_gamma(gamma))


def _scored(policy, run: _Evaluation, progress: bool) -> pd.DataFrame:
    """Every planned episode played, the bar moved a configuration at a time, the costs
    gathered into ``evaluate``'s frame."""
    task, protocol, episodes = run.task, run.protocol, run.episodes
    plan = plan_episodes(task, protocol, episodes=episodes, seed=run.seed)
    grid = protocol_grid(task, protocol)
    bar = tqdm(total=len(grid), desc=f"{task.name}/{protocol}", unit="config",
               disable=not progress)
    try:
        scores = _play_plan(policy, run, plan, lambda done: bar.update(done // episodes - bar.n))
    finally:
        bar.close()
    return _result(run, grid, scores.reshape(len(grid), episodes))


def _play_plan(policy, run: _Evaluation, plan: pd.DataFrame, done) -> np.ndarray:
    """Every planned episode's discounted cost, in plan order, in equal chunks of at most
    ``num_envs`` episodes (at most one padded instance per chunk); ``done(episodes played)``
    after each chunk."""
    task, total = run.task, len(plan)
    n_chunks = -(-total // run.num_envs)
    lockstep = -(-total // n_chunks)  # equal chunks: at most n_chunks - 1 padded instances
    disturbed = run.protocol == "disturbance"
    reset_seeds = plan["reset_seed"].to_numpy()
    forces = plan[force_columns(task)].to_numpy() if disturbed else None
    scales = {k: plan[k].to_numpy() for k in MODEL_SCALES if k in plan}
    scores = np.empty(total, np.float64)
    runner = make_runner(task, lockstep, adversary_force=disturbed,
                         physics_threads=run.physics_threads)
    try:
        with policy_mode(policy, run.torch_threads):
            for start in range(0, total, lockstep):
                sl = slice(start, min(start + lockstep, total))
                costs = runner.run(
                    policy,
                    reset_seeds[sl],
                    None if forces is None else forces[sl],
                    **{f"{k}s": v[sl] for k, v in scales.items()},
                )
                scores[sl] = discounted_cost(costs, run.gamma)
                done(sl.stop)
    finally:
        runner.close()
    return scores


def _result(run: _Evaluation, grid, per_config: np.ndarray) -> pd.DataFrame:
    """One row per configuration (its columns, the mean and std of its episodes' costs);
    the episodes themselves in ``attrs`` (``evaluate``'s docstring)."""
    task, protocol = run.task, run.protocol
    cols = config_columns(task, protocol)
    episodes = per_config.shape[1]
    result = pd.DataFrame(grid)[cols]
    result["mean_cost"] = per_config.mean(axis=1)
    result["std_cost"] = per_config.std(axis=1)
    result["episodes"] = episodes
    result.attrs = {
        "env": task.name,
        "protocol": protocol,
        "seed": run.seed,
        "gamma": run.gamma,
        "episodes": episodes,
        "config_columns": cols,
        "episode_costs": per_config.tolist(),
    }
    if task.name not in TASKS or as_task(task.name) != task:
        result.attrs["task"] = task  # a task no name resolves to: episode_frame needs it
    return result


def nominal_costs(policy, task, reset_seeds: np.ndarray, *, gamma: float = GAMMA,
                  torch_threads: int | None = 1,
                  physics_threads: int | None = None) -> np.ndarray:
    """Discounted cost of the deterministic ``policy`` on nominal ``task`` (no force), one
    episode per Gymnasium reset seed, in lockstep chunks of at most ``DEFAULT_NUM_ENVS``."""
    n = len(reset_seeds)
    scores = np.empty(n, np.float64)
    width = min(n, DEFAULT_NUM_ENVS)
    with make_runner(task, width, adversary_force=False,
                     physics_threads=physics_threads) as runner, \
            policy_mode(policy, torch_threads):
        for start in range(0, n, width):
            sl = slice(start, min(start + width, n))
            scores[sl] = discounted_cost(runner.run(policy, reset_seeds[sl]), gamma)
    return scores


def calibration_costs(
    policy,
    env: str,
    *,
    episodes: int = CALIBRATION_EPISODES,
    first_reset_seed: int = CALIBRATION_RESET_SEED,
    gamma: float = GAMMA,
    torch_threads: int | None = 1,
    physics_threads: int | None = None,
) -> pd.DataFrame:
    """The deterministic user ``policy`` on SPEC §6's reference episodes: nominal physics,
    no force, episode ``i`` reset with Gymnasium seed ``first_reset_seed + i``, the
    episodes SB3 DDPG's reference numbers were measured on, so a policy's cost compares
    with them episode for episode.

    Returns one row per episode: ``episode``, ``reset_seed``, ``discounted_cost``; ``attrs``
    holds ``env``, ``gamma``, ``episodes`` and ``first_reset_seed``.
    """
    _check_policy(policy)
    task = as_task(env)
    episodes = _check_count("episodes", episodes, allow_none=False)
    if isinstance(first_reset_seed, bool) or not isinstance(first_reset_seed, (int, np.integer)) \
            or first_reset_seed < 0:
        raise bad_value("first_reset_seed", first_reset_seed, "an integer >= 0")
    torch_threads = _check_count("torch_threads", torch_threads, allow_none=True)
    physics_threads = _check_count("physics_threads", physics_threads, allow_none=True)
    gamma = _check_gamma(gamma)
    seeds = first_reset_seed + np.arange(episodes, dtype=np.int64)
    scores = nominal_costs(policy, task, seeds, gamma=gamma, torch_threads=torch_threads,
                           physics_threads=physics_threads)
    out = pd.DataFrame({"episode": np.arange(episodes, dtype=np.int64), "reset_seed": seeds,
                        "discounted_cost": scores})
    out.attrs = {"env": task.name, "gamma": gamma, "episodes": episodes,
                 "first_reset_seed": first_reset_seed}
    return out


def episode_frame(result: pd.DataFrame) -> pd.DataFrame:
    """Long format of an ``evaluate`` result: one row per episode.

    Columns: the configuration's columns, ``config``, ``episode``, ``reset_seed``, the force
    columns, ``gear_scale``/``damping_scale`` (as in ``plan_episodes``) and
    ``discounted_cost``. Rebuilt from ``result.attrs`` (the plan is a pure function of env,
    protocol, seed and episodes), so it works on a result loaded back from pickle.
    """
    attrs = result.attrs
    needed = ("env", "protocol", "seed", "episodes", "episode_costs")
    missing = [k for k in needed if k not in attrs]
    if missing:
        raise bad_value(
            "result", f"<frame without attrs {missing}>", "a frame returned by evaluate()"
        )
    plan = plan_episodes(
        attrs.get("task") or attrs["env"], attrs["protocol"], episodes=attrs["episodes"],
        seed=attrs["seed"]
    )
    costs = np.asarray(attrs["episode_costs"], dtype=np.float64)
    if costs.shape != (plan["config"].nunique(), attrs["episodes"]):
        raise bad_value("result.attrs['episode_costs']", costs.shape, "one list per configuration")
    plan["discounted_cost"] = costs.reshape(-1)
    return plan


def across_seeds(results: Sequence[pd.DataFrame], *, ddof: int = 1) -> pd.DataFrame:
    """Per configuration, the mean and std over seeds of the per-seed mean costs.

    ``results`` are ``evaluate`` frames of one (env, protocol, algorithm) with different
    training seeds. Returns the configuration columns, ``mean_cost`` (mean of the per-seed
    means), ``std_cost`` (their std, ``ddof=1`` by default: the paper's error bars) and
    ``seeds``.
    """
    if not results:
        raise bad_value("results", results, "a non-empty list of evaluate() frames")
    cols = results[0].attrs.get("config_columns") or [
        c for c in results[0].columns if c not in ("mean_cost", "std_cost", "episodes")
    ]
    means = np.stack([r["mean_cost"].to_numpy(np.float64) for r in results])
    for r in results[1:]:
        if not r[cols].reset_index(drop=True).equals(results[0][cols].reset_index(drop=True)):
            raise bad_value("results", "<frames of different grids>", "frames of one grid")
    out = results[0][cols].reset_index(drop=True).copy()
    out["mean_cost"] = means.mean(axis=0)
    out["std_cost"] = means.std(axis=0, ddof=ddof) if len(results) > ddof else np.nan
    out["seeds"] = len(results)
    out.attrs = {}
    return out


def worst_case(result: pd.DataFrame) -> pd.Series:
    """The row of the configuration with the highest ``mean_cost``."""
    return result.loc[result["mean_cost"].idxmax()]
