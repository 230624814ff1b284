"""The two-player channel as a TorchRL transform (``envs/transform.py``) over TorchRL's own
``GymEnv``, against the project's lockstep ``MujocoBatchEnv`` (``make_env``) and the MuJoCo model.

Same seed, same user actions and forces: the two paths must give the same observations,
rewards, costs and done flags bit for bit (Reacher, Pusher, and Hopper's early termination);
the published policies' calibration, force-grid and mismatch episodes replayed on the
transform path give the bundled costs. Everything runs on CPU in seconds.
"""

from __future__ import annotations

import functools
from dataclasses import replace

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import (
    ObservationNorm,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.utils import check_env_specs, step_mdp

from mmddpg_rl.envs import ADVERSARY_ACTION, USER_ACTION, ForceSite, make_env, task_spec
from mmddpg_rl.envs.disturbance import ForceDisturbance, check_task, make_gym_env
from mmddpg_rl.envs.specs import TASKS
from mmddpg_rl.envs.transform import TwoPlayerForce, find_two_player, make_transform_env
from mmddpg_rl.errors import ConfigError

BODY = mujoco.mjtObj.mjOBJ_BODY
PAPER = ("reacher", "pusher")


# ---------------------------------------------------------------------------- helpers
def actions(task, steps: int, seed: int, force_scale: float = 1.0):
    """Uniform user actions in the action box, uniform forces in ±scale·bound (per step)."""
    box = make_gym_env(task).action_space
    rng = np.random.default_rng(seed)
    user = rng.uniform(box.low, box.high, (steps, box.shape[0])).astype(np.float32)
    b = force_scale * task.force_bound
    force = rng.uniform(-b, b, (steps, task.force_dim)).astype(np.float32)
    return user, force


def play(env, user, force=None):
    """Step ``env`` from a fresh reset; on done, reset and go on. Returns every step's
    ``next`` entries and every reset's observation."""
    td = env.reset()
    resets, steps = [td["observation"].clone()], []
    for t in range(len(user)):
        td.set(USER_ACTION, torch.as_tensor(user[t]))
        if force is not None:
            td.set(ADVERSARY_ACTION, torch.as_tensor(force[t]))
        td = env.step(td)
        nxt = td["next"]
        steps.append(nxt.select("observation", "reward", "cost", "disturbance_cost", "done",
                                "terminated", "truncated").clone())
        if nxt["done"].item():
            td = env.reset()
            resets.append(td["observation"].clone())
        else:
            td = step_mdp(td, reward_keys=env.reward_keys, done_keys=env.done_keys,
                          action_keys=env.action_keys)
    return torch.stack(steps), torch.stack(resets)


def assert_same_run(a, b):
    (sa, ra), (sb, rb) = a, b
    assert torch.equal(ra, rb), "reset observations differ"
    for key in sa.keys():
        assert sa[key].dtype == sb[key].dtype, key
        assert torch.equal(sa[key], sb[key]), key


def model_arrays(model) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(model):
        if not name.startswith("_"):
            value = getattr(model, name)
            if isinstance(value, np.ndarray):
                out[name] = value.copy()
    return out


def changed(model, nominal) -> set[str]:
    now = model_arrays(model)
    return {k for k in nominal if not np.array_equal(now[k], nominal[k], equal_nan=True)}


# ---------------------------------------------------------------------------- specs and keys
@pytest.mark.parametrize("adversary_force", [True, False])
@pytest.mark.parametrize("name", ["reacher", "pusher", "hopper", "halfcheetah"])
def test_check_env_specs_and_keys_match_disturbed_env(name, adversary_force):
    task = task_spec(name)
    env = make_transform_env(task, seed=0, adversary_force=adversary_force)
    check_env_specs(env, seed=0)
    ref = make_env(task, seed=0, adversary_force=adversary_force)
    for spec in ("full_action_spec", "full_observation_spec", "full_reward_spec",
                 "full_done_spec", "full_state_spec"):
        assert getattr(env, spec) == getattr(ref, spec), spec
    keys = set(env.full_action_spec.keys(True, True))
    assert keys == {USER_ACTION} | ({ADVERSARY_ACTION} if adversary_force else set())
    if adversary_force:
        adv = env.full_action_spec[ADVERSARY_ACTION]
        assert adv.shape == (task.force_dim,)
        assert (adv.space.high == task.force_bound).all()
        assert (adv.space.low == -task.force_bound).all()
    env.close()
    ref.close()


# ---------------------------------------------------------------------------- same physics
@pytest.mark.parametrize("name", PAPER)
def test_bitwise_equal_to_disturbed_env_over_an_episode_and_a_reset(name):
    task = task_spec(name)
    steps = task.max_episode_steps + 15  # a whole episode, a reset, part of the next
    user, force = actions(task, steps, seed=3, force_scale=3.0)  # forces beyond the bound
    ours = play(make_transform_env(task, seed=11), user, force)
    theirs = play(make_env(task, seed=11), user, force)
    assert_same_run(ours, theirs)
    s, r = ours
    assert s["truncated"].squeeze(-1).nonzero().squeeze(-1).tolist() == [task.max_episode_steps - 1]
    assert not s["terminated"].any() and len(r) == 2
    expected = (torch.as_tensor(force, dtype=torch.float64) ** 2).sum(-1).float()
    assert torch.equal(s["disturbance_cost"].squeeze(-1), expected)
    assert torch.equal(s["cost"], -s["reward"])
    # and the force acted: without it the same seed and actions go elsewhere
    free = play(make_transform_env(task, seed=11), user, np.zeros_like(force))[0]
    assert not torch.equal(free["observation"], s["observation"])


@pytest.mark.parametrize("name", PAPER)
def test_bitwise_equal_without_adversary(name):
    task = task_spec(name)
    user, _ = actions(task, 30, seed=4)
    ours = play(make_transform_env(task, seed=2, adversary_force=False), user)
    theirs = play(make_env(task, seed=2, adversary_force=False), user)
    assert_same_run(ours, theirs)
    assert (ours[0]["disturbance_cost"] == 0).all()


def test_hopper_falls_terminated_not_truncated_on_both_paths():
    task = task_spec("hopper")
    assert task.terminates
    user, _ = actions(task, 60, seed=0)
    force = np.tile(np.float32([-task.force_bound, 0.0]), (60, 1))  # pushed back: it falls
    ours = play(make_transform_env(task, seed=0), user, force)
    theirs = play(make_env(task, seed=0), user, force)
    assert_same_run(ours, theirs)
    s, resets = ours
    ends = s["done"].squeeze(-1).nonzero().squeeze(-1).tolist()
    assert ends and ends[0] < 60 < task.max_episode_steps  # it fell, long before the limit
    assert s["terminated"][ends[0]].item() and not s["truncated"].any()
    assert len(resets) == len(ends) + 1  # and both paths went on after the reset alike


@pytest.mark.parametrize("name", ["pusher", "halfcheetah"])
def test_a_batch_of_instances_is_its_lone_envs_side_by_side(name):
    """Training's env (``make_env``: the channel over the lockstep ``MujocoBatchEnv``) with
    K instances and per-instance seeds, forces and mismatch: row k is the lone
    ``GymWrapper`` env of seed k, force row k and mismatch k, bit for bit."""
    task = task_spec(name)
    seeds, gears, masses = [4, 9, 2], [1.0, 1.3, 0.7], [1.0, 0.8, 1.5]
    steps = 30
    user, force = actions(task, steps * 3, seed=5, force_scale=2.0)
    user = user.reshape(steps, 3, -1)
    force = force.reshape(steps, 3, -1)
    batch = make_env(task, seed=seeds, num_envs=3)
    channel = find_two_player(batch)
    channel.set_mismatch(gear_scale=gears, mass_scale=masses)
    assert [m.scales["gear_scale"] for m in channel.mismatches] == gears
    assert len({id(e.model) for e in channel.gym_envs}) == 3
    td = batch.reset()
    rows = []
    for t in range(steps):
        td.set(USER_ACTION, torch.as_tensor(user[t]))
        td.set(ADVERSARY_ACTION, torch.as_tensor(force[t]))
        td = batch.step(td)
        rows.append(td["next"].select("observation", "reward", "cost", "disturbance_cost",
                                      "terminated").clone())
        td = step_mdp(td, reward_keys=batch.reward_keys, done_keys=batch.done_keys,
                      action_keys=batch.action_keys)
    rows = torch.stack(rows, 1)  # [3, steps]
    for k in range(3):
        lone = make_transform_env(task, seed=seeds[k], gear_scale=gears[k],
                                  mass_scale=masses[k])
        s, _ = play(lone, user[:, k], force[:, k])
        for key in rows.keys():
            assert torch.equal(rows[k][key], s[key][: steps]), (k, key)
    with pytest.raises(ConfigError, match="gear_scale"):
        channel.set_mismatch(gear_scale=[1.0, 2.0])  # 2 values for 3 instances: one line
    assert [m.scales["gear_scale"] for m in channel.mismatches] == gears  # left as it was


# ---------------------------------------------------------------------------- the force
def test_multi_body_force_lands_in_each_bodys_row_and_axes():
    task = task_spec("halfcheetah")
    assert [(f.body, f.axes) for f in task.forces] == [("torso", "xz"), ("bfoot", "xz"),
                                                        ("ffoot", "xz")]
    env = make_transform_env(task, seed=0)
    model = find_two_player(env).gym_env.model
    xfrc = find_two_player(env).gym_env.data.xfrc_applied
    ids = {b: mujoco.mj_name2id(model, BODY, b) for b in ("torso", "bfoot", "ffoot")}
    td = env.reset()
    for w in ([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [-0.5, 0.0, 0.0, 7.0, 0.25, -1.0]):
        td.set(USER_ACTION, torch.zeros(6))
        td.set(ADVERSARY_ACTION, torch.tensor(w))
        td = step_mdp(env.step(td))
        expected = np.zeros_like(xfrc)
        for k, body in enumerate(("torso", "bfoot", "ffoot")):
            expected[ids[body], [0, 2]] = w[2 * k: 2 * k + 2]  # x and z; y and torques zero
        np.testing.assert_array_equal(xfrc, expected)
    # the Gymnasium wrapper writes the same rows (one ForceWriter for both)
    g = make_gym_env(task)
    g.reset(seed=0)
    g.step(np.zeros(6, np.float32), np.float32(w))
    np.testing.assert_array_equal(g.unwrapped.data.xfrc_applied, expected)
    env.close()


def test_composes_with_step_counter_reward_sum_observation_norm():
    task = task_spec("reacher")
    plain = make_transform_env(task, seed=5)
    env = make_transform_env(task, seed=5)
    loc, scale = torch.linspace(-1, 1, 10), torch.linspace(0.5, 2, 10)
    env.append_transform(StepCounter())
    env.append_transform(RewardSum(in_keys=["cost", "disturbance_cost"],
                                   out_keys=["episode_cost", "episode_disturbance_cost"]))
    env.append_transform(ObservationNorm(loc=loc, scale=scale, in_keys=["observation"]))
    check_env_specs(env, seed=5)
    env.set_seed(5)
    plain.set_seed(5)
    T = task.max_episode_steps
    user, force = actions(task, T, seed=6)
    a = play(env, user, force)[0]
    b = play(plain, user, force)[0]
    assert torch.equal(a["cost"], b["cost"]) and torch.equal(a["done"], b["done"])
    torch.testing.assert_close(a["observation"], b["observation"] * scale + loc)
    # the counters, read off a rollout with the same actions
    env.set_seed(5)
    i = iter(range(T))

    def policy(td):
        t = next(i)
        td.set(USER_ACTION, torch.as_tensor(user[t]))
        td.set(ADVERSARY_ACTION, torch.as_tensor(force[t]))
        return td

    r = env.rollout(T, policy, break_when_any_done=False)
    assert r["next", "step_count"].squeeze(-1).tolist() == list(range(1, T + 1))
    torch.testing.assert_close(r["next", "episode_cost"][-1], b["cost"].sum(0))
    torch.testing.assert_close(r["next", "episode_disturbance_cost"][-1],
                               b["disturbance_cost"].sum(0))


def _const_policy(force: float):
    def policy(td):
        td.set(USER_ACTION, torch.full(td.batch_size + (2,), 0.1))
        td.set(ADVERSARY_ACTION, torch.full(td.batch_size + (2,), force))
        return td

    return policy


def test_force_acts_inside_parallel_env_workers():
    make = functools.partial(make_transform_env, task_spec("reacher"))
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
    # same start, different trajectories in both workers: the force acts there
    torch.testing.assert_close(forced["observation"][:, 0], free["observation"][:, 0])
    diff = (forced["next", "observation"] - free["next", "observation"]).abs()
    assert (diff.flatten(1).amax(1) > 1e-3).all()
    torch.testing.assert_close(forced["next", "disturbance_cost"], torch.full((2, steps, 1), 18.0))
    assert (free["next", "disturbance_cost"] == 0).all()
    for key in [("next", "observation"), ("next", "cost"), ("next", "disturbance_cost")]:
        assert torch.equal(forced[key], serial_forced[key]), key


# ---------------------------------------------------------------------------- mismatch
MASS_DERIVED = {"body_mass", "body_inertia", "body_subtreemass", "body_invweight0",
                "dof_invweight0", "dof_M0", "actuator_acc0"}


@pytest.mark.parametrize("path", ["transform", "wrapper"])
@pytest.mark.parametrize("name", ["reacher", "hopper"])
def test_each_mismatch_changes_its_arrays_only_from_nominal(name, path):
    task = task_spec(name)
    if path == "transform":
        channel = find_two_player(make_transform_env(task))
        model, set_mismatch, arm = (channel.gym_env.model, channel.set_mismatch,
                                    channel.mismatch.arm_dofs)
    else:
        g = make_gym_env(task)
        model, set_mismatch, arm = g.unwrapped.model, g.set_mismatch, g.arm_dofs
    nominal = model_arrays(gym.make(task.gym_id).unwrapped.model)
    assert not changed(model, nominal)
    # the damped dofs: the arm's for Reacher, every actuated joint's (not the root) for Hopper
    assert sorted(arm.tolist()) == ([0, 1] if name == "reacher" else [3, 4, 5])
    other = np.setdiff1d(np.arange(model.nv), arm)
    n = nominal
    cases = {
        "gear_scale": ({"actuator_gear"}, lambda s: np.testing.assert_array_equal(
            model.actuator_gear[:, 0], n["actuator_gear"][:, 0] * s)),
        "damping_scale": ({"dof_damping"}, lambda s: (
            np.testing.assert_array_equal(model.dof_damping[arm], n["dof_damping"][arm] * s),
            np.testing.assert_array_equal(model.dof_damping[other], n["dof_damping"][other]))),
        "mass_scale": (MASS_DERIVED, lambda s: (
            np.testing.assert_array_equal(model.body_mass, n["body_mass"] * s),
            np.testing.assert_array_equal(model.body_inertia, n["body_inertia"] * s))),
        "friction_scale": ({"geom_friction"}, lambda s: (
            np.testing.assert_array_equal(model.geom_friction[:, 0],
                                          n["geom_friction"][:, 0] * s),
            np.testing.assert_array_equal(model.geom_friction[:, 1:],
                                          n["geom_friction"][:, 1:]))),
    }
    for key, (fields, check) in cases.items():
        for scale in (2.0, 2.0, 0.5):  # repeated: from nominal, never compounded
            set_mismatch(**{key: scale})
            assert changed(model, nominal) == fields, key
            check(scale)
        set_mismatch(**{key: 1.0})
        assert not changed(model, nominal), key  # back to the compiled model, bit for bit


def test_model_after_any_order_of_calls_is_that_of_one_call():
    task = task_spec("hopper")
    target = {"gear_scale": 1.5, "damping_scale": 0.5, "mass_scale": 2.0, "friction_scale": 0.75}
    once = make_gym_env(task, **target).unwrapped.model
    g = make_gym_env(task)
    # the last call keeps the mass of the one before: what mass derives must not depend on
    # the gear of whichever call changed the mass last
    for call in ({"mass_scale": 2.0}, {"gear_scale": 0.5, "mass_scale": 0.5},
                 {"friction_scale": 3.0, "damping_scale": 2.0, "mass_scale": 2.0}, target):
        g.set_mismatch(**call)
    assert not changed(g.unwrapped.model, model_arrays(once))
    assert (g.gear_scale, g.damping_scale, g.mass_scale, g.friction_scale) == tuple(target.values())


def test_mass_and_friction_act_alike_on_both_paths():
    task = task_spec("hopper")
    user, force = actions(task, 25, seed=1)
    kw = dict(mass_scale=1.5, friction_scale=0.5, gear_scale=0.8, damping_scale=2.0)
    ours = play(make_transform_env(task, seed=3, **kw), user, force)
    assert_same_run(ours, play(make_env(task, seed=3, **kw), user, force))
    nominal = play(make_transform_env(task, seed=3), user, force)[0]
    assert not torch.equal(nominal["observation"], ours[0]["observation"])
    for one in ({"mass_scale": 1.5}, {"friction_scale": 0.2}):
        alone = play(make_transform_env(task, seed=3, **one), user, force)[0]
        assert not torch.equal(nominal["observation"], alone["observation"]), one


@pytest.mark.parametrize("key", ["gear_scale", "damping_scale", "mass_scale",
                                 "friction_scale"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_scale_is_one_line(key, value):
    for make in (lambda: make_transform_env(task_spec("reacher"), **{key: value}),
                 lambda: make_gym_env(task_spec("reacher"), **{key: value}),
                 lambda: find_two_player(make_transform_env(task_spec("reacher"))
                                         ).set_mismatch(**{key: value})):
        with pytest.raises(ConfigError, match=key) as info:
            make()
        assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------- errors
def _one_line(call, *needles):
    with pytest.raises(ConfigError) as info:
        call()
    msg = str(info.value)
    assert "\n" not in msg, msg
    for needle in needles:
        assert needle in msg, (needle, msg)


def test_wrong_body_joint_or_id_is_one_line_naming_it():
    hopper = task_spec("hopper")
    bad_body = replace(hopper, forces=(ForceSite("nose", "xz"),))
    bad_joint = replace(hopper, arm_joints=("thigh_joint", "elbow"))
    bad_id = replace(hopper, gym_id="Hoper-v5")
    for call in (check_task, make_transform_env, make_gym_env):
        _one_line(lambda: call(bad_body), "'nose'", "'torso'", "'foot'")
        _one_line(lambda: call(bad_joint), "'elbow'", "'thigh_joint'", "'rootz'")
        _one_line(lambda: call(bad_id), "'Hoper-v5'", "Hopper-v5")
    # unnamed bodies are listed by their index (Ant's feet)
    ant = task_spec("ant")
    bad = replace(ant, forces=(ForceSite("foot", "xyz"),))
    _one_line(lambda: check_task(bad), "'foot'", "'torso'", ", 4,")


@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_named_task_resolves_against_its_model(name):
    check_task(TASKS[name])  # bodies and joints of conf/env/<name>.yaml exist


def test_transform_refuses_a_base_env_it_cannot_push():
    from torchrl.envs import GymEnv

    env = TransformedEnv(GymEnv("Pendulum-v1"), TwoPlayerForce(task_spec("reacher")))
    _one_line(lambda: env.reset(), "GymEnv or GymWrapper of a Gymnasium MuJoCo task")


def test_wrapper_keeps_its_signature_for_several_sites():
    base_env = gym.make("Walker2d-v5", disable_env_checker=True).unwrapped
    g = ForceDisturbance(base_env, [ForceSite("foot", "xz"), ForceSite("foot_left", "z")], None)
    assert g.force_dim == 3 and g.writer.rows.tolist() == [4, 4, 7]
    assert g.writer.cols.tolist() == [0, 2, 2]


# ---------------------------------------------------------------------------- published policies
@pytest.mark.parametrize("algo", ["ddpg", "mmddpg"])
@pytest.mark.parametrize("name", PAPER)
def test_published_calibration_episodes_replay_on_transform_path(name, algo):
    """results/paper's policies on SPEC §6's reference episodes (nominal, no force, reset
    seed 10000 + i, deterministic actor, γ = 0.99 over the whole episode): the bundled costs,
    to 1e-6. The actor is forwarded as the evaluation forwards it (fixed 64-row blocks):
    CPU GEMMs round a 1-row batch differently, and Pusher's contacts amplify that."""
    from mmddpg_rl.bundle import load_user_actor, run_table
    from mmddpg_rl.evaluation.rollout import _act, policy_mode

    actor, _ = load_user_actor("results/paper", name, algo, 0)
    table = run_table("results/paper", name, algo, 0, "calibration_episodes.parquet")
    env = make_transform_env(task_spec(name), adversary_force=False)
    cpu = torch.device("cpu")

    def policy(td):
        td.set(USER_ACTION, torch.from_numpy(_act(actor, td["observation"][None], cpu)[0]))
        return td

    with policy_mode(actor, 1):
        for i in range(3):
            row = table.iloc[i]
            assert row.reset_seed == 10000 + i
            td = env.reset(seed=int(row.reset_seed))
            r = env.rollout(10_000, policy, tensordict=td, auto_reset=False)
            assert r["next", "truncated"][-1].item() and len(r) == task_spec(name).max_episode_steps
            c = r["next", "cost"].squeeze(-1).double().numpy()
            cost = float((c * 0.99 ** np.arange(len(c))).sum())
            assert abs(cost - row.discounted_cost) < 1e-6, (i, cost, row.discounted_cost)
    env.close()


def test_a_pickled_env_finds_its_own_model_and_applies_the_mismatch_once():
    """An env made in one process and shipped to another (cloudpickle, as a batched env
    ships an ``EnvCreator``'s env): the copy's transform reaches the copy's MuJoCo model."""
    import pickle

    import cloudpickle

    env = make_transform_env(task_spec("reacher"), seed=0, gear_scale=2.0)
    copy = pickle.loads(cloudpickle.dumps(env))
    copy.reset()
    ours, theirs = find_two_player(env), find_two_player(copy)
    assert theirs.gym_env.model is not ours.gym_env.model
    np.testing.assert_array_equal(theirs.gym_env.model.actuator_gear[:, 0], [400.0, 400.0])
    np.testing.assert_array_equal(ours.gym_env.model.actuator_gear[:, 0], [400.0, 400.0])


@pytest.mark.parametrize("protocol", ["disturbance", "mismatch"])
@pytest.mark.parametrize("name", PAPER)
def test_published_force_and_mismatch_episodes_replay_on_transform_path(name, protocol):
    """The paper protocols' episodes of a published policy, played on the transform path:
    the planned force as the adversary's action on every step (the batched engine writes it
    once at the reset; nothing else writes ``xfrc_applied``, so both apply it on every
    step), the planned gear and damping scales as the transform's mismatch. A few rows per
    table, the bundled costs to 1e-6."""
    from mmddpg_rl.bundle import load_user_actor, run_table
    from mmddpg_rl.evaluation import plan_episodes
    from mmddpg_rl.evaluation.rollout import _act, policy_mode

    task = task_spec(name)
    actor, _ = load_user_actor("results/paper", name, "ddpg", 0)
    table = run_table("results/paper", name, "ddpg", 0, f"{protocol}_episodes.parquet")
    plan = plan_episodes(name, protocol, episodes=int(table["episode"].max()) + 1, seed=0)
    plan = plan.set_index(["config", "episode"])
    cols = ["force_x", "force_y", "force_z"][:task.force_dim]
    cpu = torch.device("cpu")

    def policy(td):
        td.set(USER_ACTION, torch.from_numpy(_act(actor, td["observation"][None], cpu)[0]))
        if protocol == "disturbance":
            td.set(ADVERSARY_ACTION, force)
        return td

    rows = np.linspace(0, len(table) - 1, 3).astype(int)
    with policy_mode(actor, 1):
        for i in rows:
            row = table.iloc[i]
            p = plan.loc[(row.config, row.episode)]
            assert p.reset_seed == row.reset_seed
            force = torch.tensor([float(p[c]) for c in cols], dtype=torch.float64)
            env = make_transform_env(task, adversary_force=protocol == "disturbance",
                                     gear_scale=float(p.gear_scale),
                                     damping_scale=float(p.damping_scale))
            td = env.reset(seed=int(row.reset_seed))
            r = env.rollout(10_000, policy, tensordict=td, auto_reset=False)
            env.close()
            c = r["next", "cost"].squeeze(-1).double().numpy()
            cost = float((c * 0.99 ** np.arange(len(c))).sum())
            assert abs(cost - row.discounted_cost) < 1e-6, (i, cost, row.discounted_cost)
