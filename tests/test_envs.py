"""The env layer (SPEC §1–2) against real MuJoCo: keys, signs, the force hook, mismatch, seeding.

Reference trajectories come from plain Gymnasium envs driven by hand (``data.xfrc_applied``
written before every step), so the tests check the physics the env layer produces, not just
its bookkeeping. Everything runs on CPU in a few seconds.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDictBase
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from mmddpg_rl.envs import (
    ADVERSARY_ACTION,
    TASKS,
    USER_ACTION,
    ForceDisturbance,
    ForceSite,
    MujocoBatchEnv,
    find_two_player,
    make_env,
    make_gym_env,
    task_spec,
)
from mmddpg_rl.errors import ConfigError

BODY = mujoco.mjtObj.mjOBJ_BODY
JOINT = mujoco.mjtObj.mjOBJ_JOINT

# SPEC §2, written out independently of mmddpg_rl.envs.specs.
EXPECTED = {
    "reacher": dict(
        gym_id="Reacher-v5",
        obs_dim=10,
        act_dim=2,
        act_bound=1.0,
        force_dim=2,
        force_bound=1.0,
        steps=50,
        body="fingertip",
    ),
    "pusher": dict(
        gym_id="Pusher-v5",
        obs_dim=23,
        act_dim=7,
        act_bound=2.0,
        force_dim=3,
        force_bound=0.5,
        steps=100,
        body="r_wrist_roll_link",
    ),
}
NAMES = sorted(EXPECTED)


# ---------------------------------------------------------------------------- helpers
def base(env) -> MujocoBatchEnv:
    return getattr(env, "base_env", env)


class Instance(NamedTuple):
    """Instance i of a ``make_env`` env as the two-player channel drives it."""

    unwrapped: object  # the bare Gymnasium MuJoCo env (.model, .data)
    body_id: int
    force_dim: int
    gear_scale: float
    damping_scale: float


def gym_of(env, i: int = 0) -> Instance:
    channel = find_two_player(env)
    writer, scales = channel._mujoco().writers[i], channel.mismatches[i].scales
    return Instance(channel.gym_envs[i], int(writer.body_ids[0]), writer.force_dim,
                    scales["gear_scale"], scales["damping_scale"])


def set_mismatch(env, *args, **kwargs) -> None:
    find_two_player(env).set_mismatch(*args, **kwargs)


def arm_joint_names(model, name: str) -> list[str]:
    names = [mujoco.mj_id2name(model, JOINT, j) for j in range(model.njnt)]
    if name == "reacher":
        return ["joint0", "joint1"]
    arm = [n for n in names if n.startswith("r_")]
    assert len(arm) == 7, names
    return arm


def dof_ids(model, joints) -> np.ndarray:
    ids = []
    for j in joints:
        jid = mujoco.mj_name2id(model, JOINT, j)
        assert jid >= 0, j
        ids.append(model.jnt_dofadr[jid])
    return np.array(ids)


def random_actions(name: str, steps: int, batch: tuple[int, ...] = (), seed: int = 0):
    e = EXPECTED[name]
    rng = np.random.default_rng(seed)
    user = rng.uniform(-e["act_bound"], e["act_bound"], (steps, *batch, e["act_dim"]))
    return user.astype(np.float32)


def const_force(name: str, steps: int, value, batch: tuple[int, ...] = ()):
    d = EXPECTED[name]["force_dim"]
    w = np.broadcast_to(np.asarray(value, dtype=np.float32), (*batch, d))
    return np.broadcast_to(w, (steps, *batch, d)).astype(np.float32).copy()


class Run(NamedTuple):
    first: TensorDictBase  # the td the first step started from (after reset)
    next: TensorDictBase  # stacked ("next", ...) entries, [T, *batch]
    qpos: np.ndarray  # qpos of every instance after every step, [T, num_envs, nq]
    last: TensorDictBase  # the td to continue stepping from


def run_env(env, user, force=None, *, td=None) -> Run:
    """Step ``env`` with per-step actions (from a fresh ``reset()`` unless ``td`` is given)."""
    td = env.reset() if td is None else td
    first = td.clone()
    outs, qpos = [], []
    for t in range(len(user)):
        td.set(USER_ACTION, torch.as_tensor(user[t]))
        if force is not None:
            td.set(ADVERSARY_ACTION, torch.as_tensor(force[t]))
        td = env.step(td)
        outs.append(td.get("next").clone())
        qpos.append(np.stack([g.data.qpos.copy() for g in base(env).gym_envs]))
        td = step_mdp(
            td,
            reward_keys=env.reward_keys,
            done_keys=env.done_keys,
            action_keys=env.action_keys,
        )
    return Run(first, torch.stack(outs), np.stack(qpos), td)


class ByHand:
    """A plain ``gym.make`` env; the force is written into ``xfrc_applied`` by hand."""

    def __init__(self, name: str, seed: int, gear_scale: float = 1.0, damping_scale: float = 1.0):
        self.name = name
        self.env = gym.make(EXPECTED[name]["gym_id"])
        model = self.env.unwrapped.model
        self.body = mujoco.mj_name2id(model, BODY, EXPECTED[name]["body"])
        assert self.body >= 0
        model.actuator_gear[:, 0] *= gear_scale
        model.dof_damping[dof_ids(model, arm_joint_names(model, name))] *= damping_scale
        # make_env(seed=s) seeds with reset(seed=s); the TorchRL reset then calls reset().
        self.env.reset(seed=seed)

    def reset(self):
        return self.env.reset()[0]

    def run(self, user, force=None):
        obs, rew, qpos = [], [], []
        data = self.env.unwrapped.data
        for t in range(len(user)):
            if force is not None:
                data.xfrc_applied[self.body, : len(force[t])] = force[t]
            o, r, *_ = self.env.step(user[t])
            obs.append(o)
            rew.append(r)
            qpos.append(data.qpos.copy())
        return np.array(obs), np.array(rew), np.array(qpos)


# ---------------------------------------------------------------------------- specs and keys
@pytest.mark.parametrize("adversary_force", [True, False])
@pytest.mark.parametrize("num_envs", [1, 3])
@pytest.mark.parametrize("name", NAMES)
def test_check_env_specs(name, num_envs, adversary_force):
    env = make_env(name, num_envs=num_envs, adversary_force=adversary_force, seed=0)
    check_env_specs(env, seed=0)
    keys = set(env.full_action_spec.keys(True, True))
    expected = {USER_ACTION} | ({ADVERSARY_ACTION} if adversary_force else set())
    assert keys == expected
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_keys_dims_and_bounds(name):
    e = EXPECTED[name]
    env = make_env(name, seed=0)
    obs_spec = env.observation_spec["observation"]
    assert obs_spec.shape == (e["obs_dim"],) and obs_spec.dtype == torch.float32

    user = env.full_action_spec[USER_ACTION]
    assert user.shape == (e["act_dim"],)
    torch.testing.assert_close(user.space.low, torch.full((e["act_dim"],), -e["act_bound"]))
    torch.testing.assert_close(user.space.high, torch.full((e["act_dim"],), e["act_bound"]))

    adv = env.full_action_spec[ADVERSARY_ACTION]
    assert adv.shape == (e["force_dim"],)
    torch.testing.assert_close(adv.space.low, torch.full((e["force_dim"],), -e["force_bound"]))
    torch.testing.assert_close(adv.space.high, torch.full((e["force_dim"],), e["force_bound"]))

    assert set(env.full_reward_spec.keys()) == {"reward", "cost", "disturbance_cost"}

    td = env.rollout(5, break_when_any_done=False)  # random actions from the spec
    for key in ["observation", ("next", "observation")]:
        assert td.get(key).dtype == torch.float32
        assert td.get(key).shape == (5, e["obs_dim"])
    for key in ["reward", "cost", "disturbance_cost", "terminated", "truncated", "done"]:
        assert td.get(("next", key)).shape == (5, 1), key
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_cost_is_minus_reward_and_matches_gym_reward(name):
    user = random_actions(name, 20, seed=1)
    env = make_env(name, seed=7)
    nxt = run_env(env, user, const_force(name, 20, 0.3)).next
    # exactly one sign flip, no rescaling
    assert torch.equal(nxt["cost"], -nxt["reward"])
    assert (nxt["cost"] >= 0).all()  # SPEC §1: cost >= 0 on both tasks
    ref = ByHand(name, 7)
    ref.reset()
    _, rew, _ = ref.run(user, const_force(name, 20, 0.3))
    # the env's own reward, untouched
    torch.testing.assert_close(
        nxt["reward"].squeeze(-1), torch.as_tensor(rew, dtype=torch.float32), rtol=0, atol=1e-6
    )
    env.close()


@pytest.mark.parametrize(
    "name,force",
    [
        ("reacher", [0.0, 0.0]),
        ("reacher", [0.6, -0.8]),
        ("reacher", [3.0, 4.0]),  # 5 N: far above the 1 N training bound
        ("reacher", [-3.3, 4.1]),
        ("pusher", [0.0, 0.0, 0.0]),
        ("pusher", [0.2, -0.5, 0.1]),
        ("pusher", [3.0, 4.0, 12.0]),  # 13 N
    ],
)
def test_disturbance_cost_is_squared_norm_of_applied_force(name, force):
    env = make_env(name, seed=0)
    w = torch.tensor(force, dtype=torch.float32)
    nxt = run_env(env, random_actions(name, 3), const_force(name, 3, force)).next
    expected = float((w.double() ** 2).sum())
    torch.testing.assert_close(
        nxt["disturbance_cost"], torch.full((3, 1), expected), rtol=1e-6, atol=0
    )
    # applied unclipped, in the world frame, torques untouched
    g = gym_of(env)
    applied = g.unwrapped.data.xfrc_applied[g.body_id]
    np.testing.assert_array_equal(applied[: len(force)], w.double().numpy())
    np.testing.assert_array_equal(applied[len(force) :], 0.0)
    if not any(force):
        assert (nxt["disturbance_cost"] == 0).all()
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_no_adversary_channel_means_zero_force(name):
    env = make_env(name, seed=3, adversary_force=False)
    user = random_actions(name, 10, seed=2)
    _, nxt, qpos, _ = run_env(env, user)
    assert (nxt["disturbance_cost"] == 0).all()
    assert not gym_of(env).unwrapped.data.xfrc_applied.any()
    ref = ByHand(name, 3)
    ref.reset()
    _, _, ref_qpos = ref.run(user)
    np.testing.assert_allclose(qpos[:, 0], ref_qpos, rtol=0, atol=1e-12)
    env.close()


@pytest.mark.parametrize("num_envs", [1, 3])
@pytest.mark.parametrize("name", NAMES)
def test_episode_truncates_at_limit_and_never_terminates(name, num_envs):
    steps = EXPECTED[name]["steps"]
    env = make_env(name, seed=0, num_envs=num_envs)
    td = env.rollout(steps + 20, break_when_any_done=True)
    T = td.shape[-1]
    assert T == steps
    nxt = td["next"]
    truncated, terminated, done = nxt["truncated"], nxt["terminated"], nxt["done"]
    assert not terminated.any()  # bootstrap-through-truncation relies on this
    assert truncated[..., -1, :].all()
    assert not truncated[..., :-1, :].any()
    assert torch.equal(done, truncated | terminated)
    env.close()


def test_episode_restarts_after_truncation():
    """Auto-reset inside a rollout: the second episode is again 50 steps long."""
    env = make_env("reacher", seed=0)
    td = env.rollout(120, break_when_any_done=False)
    trunc = td["next", "truncated"].squeeze(-1)
    assert trunc.nonzero().squeeze(-1).tolist() == [49, 99]
    assert not td["next", "terminated"].any()
    env.close()


# ---------------------------------------------------------------------------- the force hook
@pytest.mark.parametrize("name", NAMES)
def test_disturbed_body(name):
    assert task_spec(name).body == EXPECTED[name]["body"]
    assert TASKS[name].force_dim == EXPECTED[name]["force_dim"]
    assert TASKS[name].max_episode_steps == EXPECTED[name]["steps"]
    assert TASKS[name].gym_id == EXPECTED[name]["gym_id"]
    g = gym_of(make_env(name))
    model = g.unwrapped.model
    assert mujoco.mj_id2name(model, BODY, g.body_id) == EXPECTED[name]["body"]
    assert g.force_dim == EXPECTED[name]["force_dim"]


@pytest.mark.parametrize(
    "name,force",
    [
        ("reacher", [0.7, -0.4]),
        ("reacher", [3.0, 4.0]),
        ("pusher", [0.3, -0.5, 0.2]),
        ("pusher", [2.0, -2.0, 1.0]),
    ],
)
def test_force_moves_body_like_xfrc_applied_by_hand(name, force):
    seed, T = 11, 25
    user = random_actions(name, T, seed=4)
    f = const_force(name, T, force)

    env = make_env(name, seed=seed)
    first, nxt, qpos, _ = run_env(env, user, f)
    ref = ByHand(name, seed)
    obs0 = ref.reset()
    np.testing.assert_allclose(first["observation"].numpy(), obs0.astype(np.float32), atol=1e-6)
    ref_obs, _, ref_qpos = ref.run(user, f)
    np.testing.assert_allclose(qpos[:, 0], ref_qpos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(nxt["observation"].numpy(), ref_obs.astype(np.float32), atol=1e-6)

    # and the force matters: an unforced run from the same seed goes elsewhere
    free = make_env(name, seed=seed)
    free_first, free_nxt, free_qpos, _ = run_env(free, user, const_force(name, T, 0.0))
    # same initial state (same seed): the difference is the force alone
    assert torch.equal(free_first["observation"], first["observation"])
    assert np.abs(free_qpos - qpos).max() > 1e-4
    assert not torch.equal(free_nxt["observation"], nxt["observation"])
    env.close()
    free.close()


@pytest.mark.parametrize("name", NAMES)
def test_force_present_again_after_reset_and_reset_clears_it(name):
    seed = 5
    force = [1.5, -1.0, 0.5][: EXPECTED[name]["force_dim"]]
    user1, user2 = random_actions(name, 8, seed=1), random_actions(name, 12, seed=2)
    f1, f2 = const_force(name, 8, force), const_force(name, 12, force)

    env = make_env(name, seed=seed)
    g = gym_of(env)
    xfrc = g.unwrapped.data.xfrc_applied
    run_env(env, user1, f1)
    assert xfrc[g.body_id].any()
    td = env.reset()
    assert not xfrc.any(), "reset() must clear xfrc_applied"
    _, nxt2, qpos2, last = run_env(env, user2, f2, td=td)

    ref = ByHand(name, seed)
    ref.reset()
    ref.run(user1, f1)
    ref_obs0 = ref.reset()
    np.testing.assert_allclose(td["observation"].numpy(), ref_obs0.astype(np.float32), atol=1e-6)
    ref_obs, _, ref_qpos = ref.run(user2, f2)
    np.testing.assert_allclose(qpos2[:, 0], ref_qpos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(nxt2["observation"].numpy(), ref_obs.astype(np.float32), atol=1e-6)

    # a zero-force step after a forced step leaves no force behind
    nxt3 = run_env(env, random_actions(name, 1), const_force(name, 1, 0.0), td=last).next
    assert not xfrc.any()
    assert nxt3["disturbance_cost"].item() == 0.0
    env.close()


# ---------------------------------------------------------------------------- model mismatch
@pytest.mark.parametrize("name", NAMES)
def test_mismatch_scales_gear_and_arm_damping_only_from_nominal(name):
    env = make_env(name)
    model = gym_of(env).unwrapped.model
    ref_model = gym.make(EXPECTED[name]["gym_id"]).unwrapped.model
    nominal_gear = ref_model.actuator_gear.copy()
    nominal_damp = ref_model.dof_damping.copy()
    arm = dof_ids(model, arm_joint_names(model, name))
    other = np.setdiff1d(np.arange(model.nv), arm)
    assert len(other) == (2 if name == "reacher" else 4)  # target / object+goal slides
    np.testing.assert_array_equal(model.actuator_gear, nominal_gear)
    np.testing.assert_array_equal(model.dof_damping, nominal_damp)

    def check(gear, damp):
        np.testing.assert_allclose(model.actuator_gear[:, 0], nominal_gear[:, 0] * gear)
        np.testing.assert_array_equal(model.actuator_gear[:, 1:], nominal_gear[:, 1:])
        np.testing.assert_allclose(model.dof_damping[arm], nominal_damp[arm] * damp)
        np.testing.assert_array_equal(model.dof_damping[other], nominal_damp[other])

    set_mismatch(env, 2.0, 3.0)
    check(2.0, 3.0)
    set_mismatch(env, 2.0, 3.0)  # not compounded
    check(2.0, 3.0)
    set_mismatch(env, 0.5, 0.2)
    check(0.5, 0.2)
    set_mismatch(env, 1.0, 1.0)
    check(1.0, 1.0)
    env.reset()  # a reset does not undo or re-apply the scales
    set_mismatch(env, 1.5, 5.0)
    env.reset()
    check(1.5, 5.0)
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_make_env_applies_mismatch_and_it_changes_dynamics(name):
    seed, T = 2, 20
    user = random_actions(name, T, seed=3)
    env = make_env(name, seed=seed, gear_scale=1.5, damping_scale=2.0)
    g = gym_of(env)
    assert (g.gear_scale, g.damping_scale) == (1.5, 2.0)
    _, nxt, qpos, _ = run_env(env, user, const_force(name, T, 0.0))

    ref = ByHand(name, seed, gear_scale=1.5, damping_scale=2.0)
    ref.reset()
    _, _, ref_qpos = ref.run(user)
    np.testing.assert_allclose(qpos[:, 0], ref_qpos, rtol=0, atol=1e-12)

    nominal = make_env(name, seed=seed)
    nominal_qpos = run_env(nominal, user, const_force(name, T, 0.0)).qpos
    assert np.abs(nominal_qpos - qpos).max() > 1e-4
    env.close()
    nominal.close()


@pytest.mark.parametrize("name", NAMES)
def test_per_instance_mismatch_in_batched_env(name):
    gears, damps = [1.0, 1.5, 0.8], [0.2, 1.0, 5.0]
    env = make_env(name, num_envs=3)
    set_mismatch(env, gears, damps)
    nominal = gym.make(EXPECTED[name]["gym_id"]).unwrapped.model
    for i, (gs, ds) in enumerate(zip(gears, damps)):
        g = gym_of(env, i)
        model = g.unwrapped.model
        arm = dof_ids(model, arm_joint_names(model, name))
        other = np.setdiff1d(np.arange(model.nv), arm)
        assert (g.gear_scale, g.damping_scale) == (gs, ds)
        np.testing.assert_allclose(model.actuator_gear[:, 0], nominal.actuator_gear[:, 0] * gs)
        np.testing.assert_allclose(model.dof_damping[arm], nominal.dof_damping[arm] * ds)
        np.testing.assert_array_equal(model.dof_damping[other], nominal.dof_damping[other])
    # instances do not share one MjModel
    assert len({id(gym_of(env, i).unwrapped.model) for i in range(3)}) == 3

    # the per-instance scales drive the matching instance's dynamics
    seed, T = 4, 15
    user = random_actions(name, T, (3,), seed=5)
    env.set_seed(seed)
    qpos = run_env(env, user, const_force(name, T, 0.0, (3,))).qpos
    for i, (gs, ds) in enumerate(zip(gears, damps)):
        single = make_env(name, seed=seed + i, gear_scale=gs, damping_scale=ds)
        sq = run_env(single, user[:, i], const_force(name, T, 0.0)).qpos
        np.testing.assert_allclose(qpos[:, i], sq[:, 0], rtol=0, atol=1e-12)
        single.close()
    env.close()


# ---------------------------------------------------------------------------- errors
def test_bad_body_name_is_config_error():
    base_env = gym.make("Reacher-v5", disable_env_checker=True).unwrapped
    with pytest.raises(ConfigError, match="nope") as info:
        ForceDisturbance(base_env, [ForceSite("fingertip", "xy"), ForceSite("nope", "x")],
                         ("joint0",))
    msg = str(info.value)
    assert "\n" not in msg and "fingertip" in msg and "body0" in msg  # what the model has


def test_bad_joint_name_is_config_error():
    base_env = gym.make("Reacher-v5", disable_env_checker=True).unwrapped
    with pytest.raises(ConfigError, match="no_such_joint") as info:
        ForceDisturbance(base_env, [ForceSite("fingertip", "xy")], ("joint0", "no_such_joint"))
    msg = str(info.value)
    assert "\n" not in msg and "joint1" in msg and "target_x" in msg


def test_unknown_env_name_is_config_error():
    with pytest.raises(ConfigError) as info:
        make_env("no_such_task")
    msg = str(info.value)
    assert "no_such_task" in msg and "reacher" in msg and "hopper" in msg and "env.id" in msg


@pytest.mark.parametrize("n", [0, -1, 1.5])
def test_bad_num_envs_is_config_error(n):
    with pytest.raises(ConfigError, match="num_envs"):
        make_env("reacher", num_envs=n)


@pytest.mark.parametrize("kwargs", [
    dict(gear_scale=0.0),
    dict(gear_scale=-1.0),
    dict(damping_scale=0.0),
    dict(damping_scale=-0.5),
    dict(damping_scale=float("nan")),
])
def test_non_positive_scale_is_config_error(kwargs):
    key = next(iter(kwargs))
    with pytest.raises(ConfigError, match=key):
        make_env("reacher", **kwargs)
    env = make_env("pusher", num_envs=2)
    with pytest.raises(ConfigError, match=key):
        set_mismatch(env, **kwargs)
    with pytest.raises(ConfigError, match=key):
        make_gym_env(task_spec("reacher"), **kwargs)


def test_wrong_length_per_instance_scales_is_config_error():
    env = make_env("reacher", num_envs=3)
    with pytest.raises(ConfigError, match="gear_scale"):
        set_mismatch(env, [1.0, 2.0], 1.0)


# ---------------------------------------------------------------------------- batching and seeds
@pytest.mark.parametrize("name", NAMES)
def test_batched_env_matches_single_envs(name):
    seed, n, T = 21, 3, 20
    d = EXPECTED[name]["force_dim"]
    user = random_actions(name, T, (n,), seed=6)
    rng = np.random.default_rng(7)
    force = rng.uniform(-2.0, 2.0, (T, n, d)).astype(np.float32)  # per instance, per step
    force[:, 0] = 0.0  # one instance unforced

    batched = make_env(name, seed=seed, num_envs=n)
    first, nxt, qpos, _ = run_env(batched, user, force)
    assert nxt.batch_size == (T, n)
    for i in range(n):
        single = make_env(name, seed=seed + i)
        s_first, s_nxt, s_qpos, _ = run_env(single, user[:, i], force[:, i])
        assert torch.equal(first["observation"][i], s_first["observation"])
        np.testing.assert_allclose(qpos[:, i], s_qpos[:, 0], rtol=0, atol=1e-12)
        for key in ["observation", "cost", "reward", "disturbance_cost"]:
            torch.testing.assert_close(nxt[key][:, i], s_nxt[key], rtol=0, atol=0, msg=key)
        single.close()
    assert (nxt["disturbance_cost"][:, 0] == 0).all()
    # distinct seeds per instance: distinct initial states
    obs0 = first["observation"]
    assert not torch.equal(obs0[0], obs0[1]) and not torch.equal(obs0[1], obs0[2])
    batched.close()


@pytest.mark.parametrize("name", NAMES)
def test_partial_reset_resets_only_masked_instances(name):
    seed, n = 8, 3
    env = make_env(name, seed=seed, num_envs=n)
    user = random_actions(name, 5, (n,), seed=1)
    td = run_env(env, user, const_force(name, 5, 0.0, (n,))).last
    before = td["observation"].clone()
    td.set("_reset", torch.tensor([[False], [True], [False]]))
    out = env.reset(td)
    torch.testing.assert_close(out["observation"][0], before[0], rtol=0, atol=0)
    torch.testing.assert_close(out["observation"][2], before[2], rtol=0, atol=0)
    single = make_env(name, seed=seed + 1)
    single.reset()
    expected = single.reset()["observation"]  # instance 1's second reset
    torch.testing.assert_close(out["observation"][1], expected, rtol=0, atol=0)
    # the reset instance's step counter restarted, the others' did not
    assert base(env)._elapsed.tolist() == [5, 0, 5]


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_rollout_different_seed_differs(name):
    T = 30
    user = random_actions(name, T, seed=9)
    force = const_force(name, T, 0.4)
    runs = []
    for seed in (13, 13, 14):
        env = make_env(name, seed=seed)
        runs.append(run_env(env, user, force))
        env.close()
    (a, qa), (b, qb), (c, _) = [(r.next, r.qpos) for r in runs]
    for key in ["observation", "cost", "disturbance_cost"]:
        assert torch.equal(a[key], b[key]), key
    np.testing.assert_array_equal(qa, qb)
    assert not torch.equal(a["observation"], c["observation"])
    # set_seed on an existing env reproduces the make_env(seed=...) stream
    env = make_env(name)
    env.set_seed(13)
    again = run_env(env, user, force).next
    assert torch.equal(again["observation"], a["observation"])
    env.close()


# ---------------------------------------------------------------------------- worker processes
def _const_policy(force: float):
    def policy(td):
        td.set(USER_ACTION, torch.full(td.batch_size + (2,), 0.1))
        td.set(ADVERSARY_ACTION, torch.full(td.batch_size + (2,), force))
        return td

    return policy


def test_force_acts_inside_parallel_env_workers():
    make = functools.partial(make_env, "reacher")
    steps = 10
    serial = SerialEnv(2, make)
    serial.set_seed(0)
    serial_forced = serial.rollout(steps, _const_policy(3.0), break_when_any_done=False)
    serial.close()

    penv = ParallelEnv(2, make, mp_start_method="fork")
    try:
        penv.set_seed(0)
        forced = penv.rollout(steps, _const_policy(3.0), break_when_any_done=False)
        penv.set_seed(0)
        free = penv.rollout(steps, _const_policy(0.0), break_when_any_done=False)
    finally:
        penv.close()

    # same start, different trajectories: the force acts inside the workers
    torch.testing.assert_close(forced["observation"][:, 0], free["observation"][:, 0])
    diff = (forced["next", "observation"] - free["next", "observation"]).abs()
    assert (diff.flatten(1).amax(1) > 1e-3).all()  # in both workers
    torch.testing.assert_close(forced["next", "disturbance_cost"], torch.full((2, steps, 1), 18.0))
    assert (free["next", "disturbance_cost"] == 0).all()
    # and the parallel result equals the serial one
    for key in [("next", "observation"), ("next", "cost"), ("next", "disturbance_cost")]:
        torch.testing.assert_close(forced[key], serial_forced[key], rtol=0, atol=0)


def test_a_models_compiler_warning_is_printed_once_per_process(capsys, monkeypatch):
    """HalfCheetah-v5's XML uses MuJoCo's deprecated `settotalmass`, and the evaluation
    compiles the model again per grid cell: the warning once, not thousands of times; a
    warning handler of the caller's own stays in charge."""
    from mmddpg_rl.envs import disturbance

    monkeypatch.setattr(disturbance, "_WARNED", set())
    for _ in range(3):
        disturbance.make_mujoco_env("HalfCheetah-v5").close()
    assert capsys.readouterr().err.count("settotalmass") == 1
    assert mujoco.get_mju_user_warning() is None  # MuJoCo's own handler outside the compile
    seen = []
    mujoco.set_mju_user_warning(seen.append)
    try:
        disturbance.make_mujoco_env("HalfCheetah-v5").close()
        assert mujoco.get_mju_user_warning() is not None
    finally:
        mujoco.set_mju_user_warning(None)
    assert len(seen) == 1 and "settotalmass" in seen[0]
    assert "settotalmass" not in capsys.readouterr().err
