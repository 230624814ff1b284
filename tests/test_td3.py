"""TD3 on cost against hand computations: the twin critics' one target (the max of the two,
since costs are minimised) through the smoothed target action, gradient routing, and the
delayed actor and target schedule through the trainer's own update."""

from __future__ import annotations

import pytest
import torch

from conftest import compose
from test_losses import (A, A_BOUND, B, GAMMA, HIDDEN, OBS, actor_fn, assert_grads_equal,
                         assert_no_grad, critic_fn, make_batch, not_terminated, perturb_targets,
                         trainable)
from mmddpg_rl.algorithms import get_algorithm
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.validation import validate
from mmddpg_rl.envs import USER_ACTION, make_env
from mmddpg_rl.models import make_actor, make_critic
from mmddpg_rl.objectives import FusedSoftUpdate, TD3CostLoss
from mmddpg_rl.trainer import make_optimizer, update
from torchrl.objectives.utils import ValueEstimators

NETS = ("user_actor", "critic1", "critic2")


def td3_loss(*, policy_noise=0.8, noise_clip=0.5, seed=0) -> TD3CostLoss:
    torch.manual_seed(seed)
    actor = make_actor(OBS, -A_BOUND * torch.ones(A), A_BOUND * torch.ones(A), out_key=USER_ACTION,
                       hidden=HIDDEN, hidden_activation="tanh")
    critics = [make_critic(["observation", USER_ACTION], OBS + A, out_key=f"q{i}", hidden=HIDDEN,
                           hidden_activation="relu") for i in (1, 2)]
    loss = TD3CostLoss(actor, *critics, action_low=-A_BOUND * torch.ones(A),
                       action_high=A_BOUND * torch.ones(A), policy_noise=policy_noise,
                       noise_clip=noise_clip, gamma=GAMMA)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    perturb_targets(loss, NETS)
    with torch.no_grad():  # a target actor near its bounds, so the final clip acts
        for key, v in loss.target_user_actor_params.items(True, True):
            if key[-1] == "bias" and v.shape == (A,):
                v.add_(2.0)
    return loss


def hand_target(loss, batch, eps, *, smooth=True):
    p = {n: loss.__getattr__(f"target_{n}_params") for n in NETS}
    s1 = batch["next", "observation"]
    a1 = actor_fn(p["user_actor"], s1, A_BOUND)
    if smooth:
        noise = (eps * loss.policy_noise).clamp(-loss.noise_clip, loss.noise_clip)
        a1 = (a1 + A_BOUND * noise).clamp(-A_BOUND, A_BOUND)
    q1, q2 = critic_fn(p["critic1"], s1, a1), critic_fn(p["critic2"], s1, a1)
    c = batch["next", "cost"].squeeze(-1)
    return c + GAMMA * not_terminated(batch) * torch.maximum(q1, q2), a1, q1, q2


def test_twin_critics_learn_the_max_of_the_smoothed_targets():
    loss, batch = td3_loss(), make_batch()
    torch.manual_seed(11)
    out = loss.critic_losses(batch)
    torch.manual_seed(11)
    eps = torch.randn(B, A)  # the loss's one draw: the smoothing noise of each element
    y, a1, q1, q2 = hand_target(loss, batch, eps)
    # the hand computation is not trivially satisfied: the noise clip, the bound clip and
    # the max each act somewhere, and the min would give another target
    assert (eps.abs() * loss.policy_noise > loss.noise_clip).any()
    assert (a1.abs() == A_BOUND).any() and (a1.abs() < A_BOUND).any()
    assert (q1 > q2).any() and (q2 > q1).any()
    live = {n: loss.__getattr__(f"{n}_params") for n in ("critic1", "critic2")}
    a, s = batch["user", "action"], batch["observation"]
    for i, name in ((1, "critic1"), (2, "critic2")):
        q = critic_fn(live[name], s, a)
        torch.testing.assert_close(out[f"loss_critic{i}"], 0.5 * (q - y).pow(2).mean())
    torch.testing.assert_close(out["target_value"], y.mean())
    # the terminated row does not bootstrap, the truncated-only one does
    assert not torch.isclose(y, batch["next", "cost"].squeeze(-1)).all()


def test_without_noise_the_target_is_the_target_actors_action():
    loss, batch = td3_loss(policy_noise=0.0), make_batch(1)
    out = loss.critic_losses(batch)
    y, _, _, _ = hand_target(loss, batch, None, smooth=False)
    torch.testing.assert_close(out["target_value"], y.mean())


def test_gradient_routing():
    loss, batch = td3_loss(), make_batch(2)
    critic, actor = loss.critic_losses(batch), loss.actor_losses(batch)
    params = {n: trainable(loss.__getattr__(f"{n}_params")) for n in NETS}
    for i, other in ((1, 2), (2, 1)):
        assert_no_grad(critic[f"loss_critic{i}"], params[f"critic{other}"], f"critic{i}->{other}")
        assert_no_grad(critic[f"loss_critic{i}"], params["user_actor"], f"critic{i}->actor")
    for n in ("critic1", "critic2"):
        assert_no_grad(actor["loss_user"], params[n], f"actor loss -> {n}")
    # the user descends Q1 only (Fujimoto et al.), through its own action
    p1 = loss.critic1_params
    hand = critic_fn(p1.detach(), batch["observation"],
                     actor_fn(loss.user_actor_params, batch["observation"], A_BOUND)).mean()
    assert_grads_equal(actor["loss_user"], hand, params["user_actor"])


def test_delayed_actor_and_targets_through_the_trainers_update():
    cfg = compose(["algo=td3", "env=reacher"])
    validate(cfg)
    assert (cfg.algo.policy_noise, cfg.algo.noise_clip, cfg.algo.policy_delay) == (0.2, 0.5, 2)
    algo = get_algorithm("td3")
    assert not algo.uses_force and not algo.paper
    env = make_env("reacher", seed=0, adversary_force=False, init_tracker=False)
    torch.manual_seed(0)
    parts = algo.build(cfg, env)
    parts.loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.algo.gamma)
    batch = env.rollout(64, break_when_any_done=False)
    env.close()
    opt, upd = make_optimizer(parts), FusedSoftUpdate(parts.loss, tau=cfg.algo.tau)

    def snap(*sets):
        return [v.clone() for s in sets
                for v in parts.loss.__getattr__(f"{s}_params").values(True, True)]

    def moved(before, *sets):
        return any(not torch.equal(x, y) for x, y in zip(before, snap(*sets)))

    targets = [f"target_{n}" for n in NETS]
    for u in range(4):
        actor, critics, target = snap("user_actor"), snap("critic1", "critic2"), snap(*targets)
        out = update(parts, opt, upd, batch, u)
        delayed = u % 2 == 1  # after the 2nd, 4th, ... critic step, as Fujimoto et al.
        assert moved(critics, "critic1", "critic2"), u
        assert moved(actor, "user_actor") == delayed, u
        assert moved(target, *targets) == delayed, u
        assert torch.isnan(out["user_grad_norm"]) != delayed, u
    assert parts.active_losses(0) == ("loss_critic1", "loss_critic2")
    assert parts.active_losses(1) == ("loss_critic1", "loss_critic2", "loss_user")


@pytest.mark.parametrize("override", ["algo.policy_delay=0", "algo.noise_clip=-1",
                                      "algo.policy_noise=-0.1"])
def test_bad_values_are_refused(override):
    with pytest.raises(ConfigError):
        validate(compose(["algo=td3", override]))


@pytest.mark.parametrize("noise", [0.2, 0.0])
def test_seeds_trained_together_draw_their_own_smoothing_noise(noise):
    """Under the seed batch's vmap a loss may sample: two seeds with the same parameters and
    minibatch get different targets from their own draws (and equal ones without noise)."""
    from test_seed_batch import _setup

    from mmddpg_rl.seed_batch import SeedBatchLoss

    _, env, members, stacked = _setup("td3", f"algo.policy_noise={noise}")
    batch = env.rollout(16, break_when_any_done=False)
    with torch.no_grad():  # seed 1 := seed 0, parameters and data
        for p in stacked.loss.parameter_sets().values():
            for v in p.values(True, True):
                v[1] = v[0]
    out = SeedBatchLoss(stacked.loss).critic_losses(torch.stack([batch, batch, batch]))
    y = out["target_value"]
    assert torch.isfinite(y).all()
    assert (y[0] != y[1]).item() == (noise > 0), y
    env.close()
