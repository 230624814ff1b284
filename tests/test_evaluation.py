"""The robustness evaluation suite (SPEC §4) against real MuJoCo, with tiny episode counts.

Reference numbers come from plain Gymnasium envs (``make_gym_env``, and the one-episode-at-a-
time loop ``run_reference_episode``), so the tests check what the batched engine computes,
not only its bookkeeping: its observations and costs equal Gymnasium's step by step. The
applied forces and model parameters are recorded by wrapping ``BatchedMujoco.step``.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest
import torch
from tensordict.nn import InteractionType, TensorDictModule, interaction_type

from mmddpg_rl.envs import USER_ACTION, make_gym_env, task_spec
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.evaluation import (
    CALIBRATION_EPISODES,
    CALIBRATION_RESET_SEED,
    PAPER_EPISODES,
    LockstepRunner,
    across_seeds,
    calibration_costs,
    config_columns,
    discounted_cost,
    episode_draws,
    episode_frame,
    evaluate,
    plan_episodes,
    protocol_grid,
    run_reference_episode,
    sample_forces,
    worst_case,
)
from mmddpg_rl.evaluation.physics import BatchedMujoco
from mmddpg_rl.evaluation.rollout import policy_mode
from mmddpg_rl.models import make_actor

STEPS = {"reacher": 50, "pusher": 100}


@pytest.fixture(scope="module", autouse=True)
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _policy(env: str, seed: int = 0) -> TensorDictModule:
    gym_env = make_gym_env(task_spec(env))
    torch.manual_seed(seed)
    low = torch.as_tensor(gym_env.action_space.low)
    high = torch.as_tensor(gym_env.action_space.high)
    return make_actor(gym_env.observation_space.shape[0], low, high, out_key=USER_ACTION)


@pytest.fixture(scope="module")
def policies():
    return {env: _policy(env) for env in STEPS}


def _force_cols(env):
    return [c for c in ("force_x", "force_y", "force_z")][: task_spec(env).force_dim]


# ---------------------------------------------------------------------------- grids
def test_grids_are_spec_section_4():
    reacher = protocol_grid("reacher", "disturbance")
    assert len(reacher) == 20
    assert {(c["mean_magnitude"], c["std"]) for c in reacher} == {
        (m, s) for m in (0, 1, 2, 3, 5) for s in (0, 0.5, 1, 2)
    }
    assert all(set(c) == {"mean_magnitude", "std"} for c in reacher)

    pusher = protocol_grid("pusher", "disturbance")
    assert [(c["std_x"], c["std_y"], c["std_z"]) for c in pusher] == [
        (0.5, 0.5, 0.2),
        (1, 1, 0.5),
        (2, 2, 1),
    ]
    for env in ("reacher", "pusher"):
        cells = protocol_grid(env, "mismatch")
        assert len(cells) == 25
        assert {(c["gear_scale"], c["damping_scale"]) for c in cells} == {
            (g, d) for g in (0.5, 0.8, 1, 1.2, 1.5) for d in (0.2, 0.5, 1, 2, 5)
        }
        assert config_columns(env, "mismatch") == ["gear_scale", "damping_scale"]
    assert config_columns("reacher", "disturbance") == ["mean_magnitude", "std"]
    assert config_columns("pusher", "disturbance") == ["std_x", "std_y", "std_z"]
    assert PAPER_EPISODES == {"disturbance": 500, "mismatch": 100}
    # episodes=None means the paper's counts
    assert len(plan_episodes("reacher", "disturbance")) == 20 * 500
    assert len(plan_episodes("pusher", "mismatch")) == 25 * 100


# ---------------------------------------------------------------------------- errors
class _Recorder(TensorDictModule):
    """A policy that counts its calls and records the mode it was called in."""

    def __init__(self, act_dim: int):
        super().__init__(torch.nn.Identity(), in_keys=["observation"], out_keys=[USER_ACTION])
        self.act_dim = act_dim
        self.calls = 0
        self.modes = set()

    def forward(self, td, *args, **kwargs):
        self.calls += 1
        self.modes.add((interaction_type(), torch.is_grad_enabled(), self.training))
        td.set(USER_ACTION, torch.zeros(td.batch_size + (self.act_dim,)))
        return td


@pytest.mark.parametrize(
    "kwargs, key",
    [
        (dict(env="no_such_task", protocol="disturbance"), "env='no_such_task'"),
        (dict(env="reacher", protocol="wind"), "protocol='wind'"),
        (dict(env="reacher", protocol="mismatch", episodes=0), "episodes=0"),
        (dict(env="reacher", protocol="mismatch", episodes=2.5), "episodes=2.5"),
        (dict(env="reacher", protocol="mismatch", episodes=True), "episodes=True"),
        (dict(env="reacher", protocol="mismatch", seed=-1), "seed=-1"),
        (dict(env="reacher", protocol="mismatch", num_envs=0), "num_envs=0"),
        (dict(env="reacher", protocol="mismatch", gamma=1.5), "gamma=1.5"),
        (dict(env="reacher", protocol="mismatch", torch_threads=0), "torch_threads=0"),
        (dict(env="reacher", protocol="mismatch", physics_threads=0), "physics_threads=0"),
    ],
)
def test_clear_errors_before_any_work(kwargs, key):
    policy = _Recorder(2)
    with pytest.raises(ConfigError) as err:
        evaluate(policy, progress=False, **kwargs)
    assert key in str(err.value) and "not allowed" in str(err.value)
    assert policy.calls == 0


def test_unknown_names_list_what_is_allowed():
    with pytest.raises(ConfigError, match=r"protocol='wind'.*disturbance.*mismatch"):
        protocol_grid("reacher", "wind")
    with pytest.raises(ConfigError, match=r"env='no_such_task'.*pusher.*reacher"):
        protocol_grid("no_such_task", "mismatch")
    with pytest.raises(ConfigError, match="protocol"):
        plan_episodes("pusher", "Disturbance")
    wrong = TensorDictModule(torch.nn.Identity(), in_keys=["observation"], out_keys=["action"])
    with pytest.raises(ConfigError, match=r"policy=.*\('user', 'action'\)"):
        evaluate(wrong, "reacher", "mismatch", episodes=1, progress=False)


def test_policy_runs_deterministic_without_grad_in_eval_mode():
    policy = _Recorder(2)
    policy.train()
    threads = torch.get_num_threads()
    evaluate(policy, "reacher", "mismatch", episodes=1, progress=False, torch_threads=1)
    assert policy.modes == {(InteractionType.DETERMINISTIC, False, False)}
    assert policy.training and torch.get_num_threads() == threads


# ---------------------------------------------------------------------------- sampling
def test_reacher_force_distribution():
    n = 4000
    _, angles, normals = episode_draws(3, n)
    u = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    # direction: uniform on the circle
    assert np.abs(u.mean(axis=0)).max() < 4 / math.sqrt(2 * n)
    counts = np.histogram(angles, bins=8, range=(0, 2 * np.pi))[0]
    assert np.abs(counts - n / 8).max() < 5 * math.sqrt(n / 8)
    # sigma = 0: exactly magnitude m along u
    w = sample_forces("reacher", {"mean_magnitude": 3.0, "std": 0.0}, n, seed=3)
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), 3.0, rtol=1e-12)
    np.testing.assert_allclose(w, 3.0 * u, rtol=1e-12)
    # w ~ N(m u, sigma^2 I2): residual zero mean, std sigma per axis, uncorrelated
    w = sample_forces("reacher", {"mean_magnitude": 2.0, "std": 1.0}, n, seed=3)
    res = w - 2.0 * u
    assert np.abs(res.mean(axis=0)).max() < 4 / math.sqrt(n)
    np.testing.assert_allclose(res.std(axis=0), 1.0, atol=0.05)
    assert abs(np.corrcoef(res.T)[0, 1]) < 0.06
    assert np.abs(w.mean(axis=0)).max() < 4 * math.sqrt(5 / n)  # mean force ~ 0 overall
    assert np.all(sample_forces("reacher", {"mean_magnitude": 0.0, "std": 0.0}, 10) == 0)


def test_pusher_force_distribution():
    n = 4000
    w = sample_forces("pusher", {"std_x": 1.0, "std_y": 1.0, "std_z": 0.5}, n, seed=5)
    assert w.shape == (n, 3)
    assert np.abs(w.mean(axis=0) / [1, 1, 0.5]).max() < 4 / math.sqrt(n)
    np.testing.assert_allclose(w.std(axis=0), [1.0, 1.0, 0.5], rtol=0.05)
    assert np.abs(np.corrcoef(w.T) - np.eye(3)).max() < 0.06


def test_draws_depend_on_seed_and_episode_only():
    a = episode_draws(0, 10)
    b = episode_draws(0, [7, 3])
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[[7, 3]], y)
    c = episode_draws(1, 10)
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[1], c[1])
    assert np.all((a[0] >= 0) & (a[0] < 2**31))
    cfg = {"mean_magnitude": 1.0, "std": 0.5}
    np.testing.assert_array_equal(
        sample_forces("reacher", cfg, 5, seed=2), sample_forces("reacher", cfg, 20, seed=2)[:5]
    )


# ---------------------------------------------------------------------------- the engine
def _gym_episode(env_, action_seq, reset_seed, force):
    """Observations ``[T+1, obs]`` and costs ``[T]`` of a plain Gymnasium episode."""
    obs, _ = env_.reset(seed=int(reset_seed))
    observations, costs = [obs], []
    for action in action_seq:
        obs, reward, terminated, truncated, _ = env_.step(action, force)
        assert not terminated and not truncated
        observations.append(obs)
        costs.append(-reward)
    return np.stack(observations), np.array(costs)


@pytest.mark.parametrize("env", ["reacher", "pusher"])
def test_batched_physics_equals_gymnasium_step_by_step(env):
    # Per episode: (gear, damping, force): nominal, a force, mismatch cells, both at once.
    task = task_spec(env)
    d = task.force_dim
    rng = np.random.default_rng(7)
    cells = [
        (1.0, 1.0, np.zeros(d)),
        (1.0, 1.0, rng.normal(0.0, 3.0, d)),
        (0.5, 5.0, np.zeros(d)),
        (1.5, 0.2, np.zeros(d)),
        (1.2, 2.0, rng.normal(0.0, 3.0, d)),
    ]
    n, steps = len(cells), 30
    seeds = rng.integers(0, 2**31, n)
    gears, damps = np.array([c[0] for c in cells]), np.array([c[1] for c in cells])
    forces = np.stack([c[2] for c in cells])
    gym_env = make_gym_env(task)
    act_dim = gym_env.action_space.shape[0]
    high = gym_env.action_space.high
    # float32 as the policy emits them, partly beyond the control range (MuJoCo clamps ctrl;
    # the control cost uses the unclamped action, as in Gymnasium)
    actions = (rng.uniform(-1.5, 1.5, (steps, n, act_dim)) * high).astype(np.float32)
    for threads in (1, 2):
        physics = BatchedMujoco(task, n + 2, nthread=threads)  # two idle simulations
        obs = [physics.reset(seeds, forces, gears, damps)]
        costs = []
        for t in range(steps):
            o, c = physics.step(actions[t])
            obs.append(o)
            costs.append(c)
        obs, costs = np.stack(obs, axis=1), np.stack(costs, axis=1)
        assert obs.dtype == costs.dtype == np.float64
        for i in range(n):
            gym_env.set_mismatch(gears[i], damps[i])
            ref_obs, ref_costs = _gym_episode(gym_env, actions[:, i], seeds[i], forces[i])
            np.testing.assert_array_equal(obs[i], ref_obs)  # exactly, step by step
            np.testing.assert_array_equal(costs[i], ref_costs)
        # and the mismatch really changed the trajectories
        assert not np.array_equal(obs[0, 1:], obs[2, 1:])


@pytest.fixture
def recorded_steps(monkeypatch):
    """After every ``BatchedMujoco.step``, each running simulation's xfrc, gear, damping."""
    records = []  # one list per reset (chunk) of one list per step of per-simulation dicts
    original_reset, original_step = BatchedMujoco.reset, BatchedMujoco.step

    def reset(self, *args, **kwargs):
        records.append([])
        return original_reset(self, *args, **kwargs)

    def step(self, action):
        out = original_step(self, action)
        records[-1].append(
            [
                dict(
                    xfrc=self.xfrc_applied[i].copy(),
                    gear=self.model(i).actuator_gear[:, 0].copy(),
                    damping=self.model(i).dof_damping.copy(),
                )
                for i in range(self.running)
            ]
        )
        return out

    monkeypatch.setattr(BatchedMujoco, "reset", reset)
    monkeypatch.setattr(BatchedMujoco, "step", step)
    return records


def _by_episode(records, plan, steps):
    """Group step records per planned episode (chunks play the plan's rows in order)."""
    grouped, row = {}, 0
    for chunk in records:
        assert len(chunk) == steps
        for i in range(len(chunk[0])):
            grouped[row] = [chunk[t][i] for t in range(steps)]
            row += 1
    assert sorted(grouped) == list(range(len(plan)))
    return grouped


@pytest.mark.parametrize("env, episodes, num_envs", [("reacher", 2, 16), ("pusher", 3, 4)])
def test_force_is_drawn_once_and_held_for_the_episode(
    recorded_steps, policies, env, episodes, num_envs
):
    result = evaluate(
        policies[env], env, "disturbance", episodes=episodes, num_envs=num_envs, progress=False
    )
    plan = plan_episodes(env, "disturbance", episodes=episodes)
    grouped = _by_episode(recorded_steps, plan, STEPS[env])
    task = task_spec(env)
    d = task.force_dim
    body = make_gym_env(task).body_id
    for row, recs in grouped.items():
        expected = plan.loc[row, _force_cols(env)].to_numpy(np.float64)
        applied = np.stack([r["xfrc"] for r in recs])  # [steps, nbody, 6]
        # the planned force (float64, as planned) on every step of the episode, on the
        # task's body only, no torque
        np.testing.assert_array_equal(applied[:, body, :d], np.tile(expected, (len(recs), 1)))
        assert np.all(applied[:, body, d:] == 0)
        assert np.all(np.delete(applied, body, axis=1) == 0)
    # different episodes get different forces (except the zero-force config)
    forces = plan[_force_cols(env)].to_numpy()
    nonzero = np.abs(forces).sum(axis=1) > 0
    assert len(np.unique(forces[nonzero], axis=0)) == nonzero.sum()
    assert list(result["episodes"]) == [episodes] * len(result)


@pytest.mark.parametrize("env", ["reacher", "pusher"])
def test_mismatch_cells_scale_gear_and_arm_damping_only(recorded_steps, policies, env):
    num_envs = 10
    result = evaluate(policies[env], env, "mismatch", episodes=1, num_envs=num_envs, progress=False)
    plan = plan_episodes(env, "mismatch", episodes=1)
    grouped = _by_episode(recorded_steps, plan, STEPS[env])
    nominal = make_gym_env(task_spec(env))
    nominal_gear = nominal.unwrapped.model.actuator_gear[:, 0].copy()
    nominal_damping = nominal.unwrapped.model.dof_damping.copy()
    arm = nominal.arm_dofs
    others = np.setdiff1d(np.arange(len(nominal_damping)), arm)
    for row, recs in grouped.items():
        gear, damping = plan.loc[row, ["gear_scale", "damping_scale"]]
        for r in recs:
            np.testing.assert_allclose(r["gear"] / nominal_gear, gear, rtol=1e-12)
            np.testing.assert_allclose(
                r["damping"][arm], nominal_damping[arm] * damping, rtol=1e-12
            )
            np.testing.assert_array_equal(r["damping"][others], nominal_damping[others])
            assert np.all(r["xfrc"] == 0)
    assert len(arm) == len(task_spec(env).arm_joints)
    # and the cells really change the outcome
    assert result["mean_cost"].nunique() == len(result)


# ---------------------------------------------------------------------------- numbers
def test_matches_plain_gymnasium_loop(policies):
    env = "reacher"
    task = task_spec(env)
    gym_env = make_gym_env(task)
    for protocol in ("disturbance", "mismatch"):
        result = evaluate(policies[env], env, protocol, episodes=2, num_envs=13, progress=False)
        frame = episode_frame(result)
        for row in frame.itertuples():
            force = [getattr(row, c) for c in _force_cols(env)]
            costs = run_reference_episode(
                policies[env], task, row.reset_seed, force, row.gear_scale, row.damping_scale,
                env=gym_env,
            )
            assert row.discounted_cost == pytest.approx(discounted_cost(costs), rel=1e-4)


@pytest.mark.parametrize("protocol", ["disturbance", "mismatch"])
def test_pusher_matches_gymnasium_loop_with_the_same_forward(policies, protocol):
    # Pusher's contacts amplify last-bit action differences (batch-1 vs batched GEMMs), so
    # the reference computes the action inside the same block-sized forward; then the
    # numbers are the same to the last bit.
    env = "pusher"
    task = task_spec(env)
    result = evaluate(policies[env], env, protocol, episodes=2, num_envs=20, progress=False)
    frame = episode_frame(result)
    gym_env = make_gym_env(task)
    for row in frame.iloc[:: max(1, len(frame) // 6)].itertuples():
        force = [getattr(row, c) for c in _force_cols(env)]
        costs = run_reference_episode(
            policies[env], task, row.reset_seed, force, row.gear_scale, row.damping_scale,
            env=gym_env, block_forward=True,
        )
        assert row.discounted_cost == discounted_cost(costs)


@pytest.mark.parametrize("env", ["reacher", "pusher"])
def test_calibration_episodes_are_spec_section_6s(policies, env):
    """SB3 DDPG's reference episodes (SPEC §6): nominal, no force, reset seeds 10000 + i;
    each equals the plain Gymnasium episode of that seed."""
    assert (CALIBRATION_EPISODES, CALIBRATION_RESET_SEED) == (50, 10_000)
    got = calibration_costs(policies[env], env, episodes=3)
    assert got["reset_seed"].tolist() == [10_000, 10_001, 10_002]
    assert got["episode"].tolist() == [0, 1, 2] and got.attrs["first_reset_seed"] == 10_000
    gym_env = make_gym_env(task_spec(env))
    for row in got.itertuples():
        costs = run_reference_episode(policies[env], task_spec(env), row.reset_seed,
                                      env=gym_env, block_forward=True)
        assert row.discounted_cost == discounted_cost(costs)
    policy = _Recorder(2)
    for kwargs, key in ((dict(episodes=0), "episodes=0"),
                        (dict(first_reset_seed=-1), "first_reset_seed=-1"),
                        (dict(gamma=0.0), "gamma=0.0")):
        with pytest.raises(ConfigError, match=re.escape(key)):
            calibration_costs(policy, "reacher", **kwargs)
    assert policy.calls == 0


def test_independent_of_lockstep_chunks(policies):
    env = "pusher"
    runs = [
        evaluate(policies[env], env, "mismatch", episodes=2, num_envs=n, progress=False)
        for n in (50, 7, 16)
    ]
    for other in runs[1:]:
        np.testing.assert_array_equal(
            np.asarray(other.attrs["episode_costs"]), np.asarray(runs[0].attrs["episode_costs"])
        )
        pd.testing.assert_frame_equal(other, runs[0])
    reacher = policies["reacher"]
    r1 = evaluate(reacher, "reacher", "disturbance", episodes=2, num_envs=1, progress=False)
    r40 = evaluate(reacher, "reacher", "disturbance", episodes=2, progress=False)
    np.testing.assert_array_equal(
        np.asarray(r1.attrs["episode_costs"]), np.asarray(r40.attrs["episode_costs"])
    )
    # nor on the physics threads
    for threads in (1, 2):
        other = evaluate(
            policies[env], env, "mismatch", episodes=2, num_envs=50, progress=False,
            physics_threads=threads,
        )
        pd.testing.assert_frame_equal(other, runs[0])
        assert other.attrs == runs[0].attrs


def test_same_seed_same_numbers_other_seed_other_numbers(policies):
    env = "reacher"
    a = evaluate(policies[env], env, "disturbance", episodes=3, num_envs=25, seed=4, progress=False)
    b = evaluate(policies[env], env, "disturbance", episodes=3, num_envs=25, seed=4, progress=False)
    pd.testing.assert_frame_equal(a, b)
    assert a.attrs == b.attrs
    c = evaluate(policies[env], env, "disturbance", episodes=3, num_envs=25, seed=5, progress=False)
    assert not np.allclose(a["mean_cost"], c["mean_cost"])


def test_discounting_of_a_known_sequence():
    assert discounted_cost([1.0, 2.0, 3.0], 0.5) == pytest.approx(1 + 2 * 0.5 + 3 * 0.25)
    assert discounted_cost([1.0, 2.0, 3.0], 1.0) == pytest.approx(6.0)
    batch = discounted_cost(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 4.0]]), 0.9)
    np.testing.assert_allclose(batch, [1.0, 4 * 0.81])
    assert discounted_cost(np.ones(50)) == pytest.approx((1 - 0.99**50) / (1 - 0.99))


def test_one_real_episode_recomputed_by_hand(policies):
    env = "reacher"
    task = task_spec(env)
    gamma = 0.9
    result = evaluate(policies[env], env, "disturbance", episodes=2, gamma=gamma, progress=False)
    frame = episode_frame(result)
    row = frame[(frame["mean_magnitude"] == 3.0) & (frame["std"] == 1.0)].iloc[1]
    # the per-step costs of that episode, played alone in a lockstep runner ...
    with LockstepRunner(task, 1, adversary_force=True) as runner, policy_mode(policies[env]):
        steps = runner.run(
            policies[env],
            np.array([row["reset_seed"]]),
            row[_force_cols(env)].to_numpy(np.float64)[None],
        )[0]
    # ... are the plain Gymnasium loop's (cost = -reward) ...
    reference = run_reference_episode(
        policies[env], task, int(row["reset_seed"]), row[_force_cols(env)].to_numpy(np.float64),
        block_forward=True,
    )
    np.testing.assert_array_equal(steps, reference)
    assert steps.shape == (50,) and np.all(steps > 0)
    # ... and the score is their discounted sum over the full episode
    by_hand = 0.0
    for k, c in enumerate(steps):
        by_hand += gamma**k * c
    assert row["discounted_cost"] == pytest.approx(by_hand, rel=1e-12)


# ---------------------------------------------------------------------------- frames
def test_result_frames(policies, capsys):
    env = "pusher"
    result = evaluate(policies[env], env, "disturbance", episodes=2, progress=True)
    assert "config" in capsys.readouterr().err  # the tqdm bar, over configurations
    assert list(result.columns) == ["std_x", "std_y", "std_z", "mean_cost", "std_cost", "episodes"]
    costs = np.asarray(result.attrs["episode_costs"])
    assert costs.shape == (3, 2)
    np.testing.assert_allclose(result["mean_cost"], costs.mean(axis=1))
    np.testing.assert_allclose(result["std_cost"], costs.std(axis=1))
    frame = episode_frame(result)
    assert list(frame.columns) == [
        "std_x", "std_y", "std_z", "config", "episode", "reset_seed",
        "force_x", "force_y", "force_z", "gear_scale", "damping_scale", "discounted_cost",
    ]
    assert list(frame["episode"]) == [0, 1] * 3
    by_config = frame.groupby("config")["discounted_cost"].mean()
    np.testing.assert_allclose(by_config, result["mean_cost"])
    # results of several policies still concatenate (attrs are plain lists)
    other = evaluate(_policy(env, seed=1), env, "disturbance", episodes=2, progress=False)
    both = pd.concat([result.assign(policy=0), other.assign(policy=1)], ignore_index=True)
    assert len(both) == 6
    summary = across_seeds([result, other])
    assert list(summary.columns) == ["std_x", "std_y", "std_z", "mean_cost", "std_cost", "seeds"]
    means = np.stack([result["mean_cost"], other["mean_cost"]])
    np.testing.assert_allclose(summary["mean_cost"], means.mean(axis=0))
    np.testing.assert_allclose(summary["std_cost"], means.std(axis=0, ddof=1))
    assert worst_case(result)["mean_cost"] == result["mean_cost"].max()
    mismatch = evaluate(policies["reacher"], "reacher", "mismatch", episodes=1, progress=False)
    assert list(mismatch.columns) == [
        "gear_scale", "damping_scale", "mean_cost", "std_cost", "episodes"
    ]
    assert mismatch.attrs["protocol"] == "mismatch" and mismatch.attrs["gamma"] == 0.99
