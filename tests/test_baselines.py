"""The paper's baselines (SPEC §3): RARL, PR-DDPG and NR-DDPG.

The losses run on tiny hand-built networks (linear actors, a critic that is linear plus a
quadratic term so that NR's "mix the actions" and PR's "mix the values" really differ), and
every output is recomputed here in plain torch from the same hand-set tensors. Target
networks are set to values distinct from the online ones, and the batch holds a terminated
transition (no bootstrap) and a truncated-only one (must bootstrap); each hand computation is
also shown to differ from its plausible mistakes (online instead of target nets, ``done``
instead of ``terminated``, the other mode's mixing), so a match means something.

The rest checks the parts the registry builds on the real MuJoCo envs: gradient routing,
the mixing module of the PR/NR exploration policy, which env channel the adversary reaches,
the update schedules, and Hydra composition of the three algo configs. No training runs here.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import torch
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from mmddpg_rl.algorithms import REGISTRY, get_algorithm
from mmddpg_rl.config import AlgoConfig
from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.validation import validate
from mmddpg_rl.envs import ADVERSARY_ACTION, USER_ACTION, make_env
from mmddpg_rl.objectives import (ActionRobustLoss, ActionRobustMixing, ForceAdversaryLoss,
                                  RARLLoss)
from mmddpg_rl.objectives.action_robust import USER_POLICY_ACTION
from mmddpg_rl.run_set import buffer_keys as _buffer_keys

ROOT = Path(__file__).resolve().parent.parent
B, OBS, A, W = 5, 3, 2, 2
GAMMA = 0.9  # not the 0.99 default
ALPHA = 0.3  # not the 0.1 default: a wrong weight would go unnoticed less easily
TERMINATED_ROW, TRUNCATED_ROW = 1, 3
TINY = ["algo.actor_hidden=[8]", "algo.critic_hidden=[8]"]


# --------------------------------------------------------------------------- tiny networks
class QuadCritic(nn.Module):
    """Q(x) = w·x + b + ½·k·‖x‖², x = cat(inputs): nonlinear in the action."""

    def __init__(self, width: int):
        super().__init__()
        self.lin = nn.Linear(width, 1)
        self.k = nn.Parameter(torch.ones(1))

    def forward(self, *inputs):
        x = torch.cat(inputs, dim=-1)
        return self.lin(x) + 0.5 * self.k * x.pow(2).sum(-1, keepdim=True)


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def actor_tensors(seed, out, bias=0.0):
    g = _gen(seed)
    return {"weight": torch.randn(out, OBS, generator=g) * 0.7,
            "bias": torch.randn(out, generator=g) * 0.3 + bias}


def critic_tensors(seed, width):
    g = _gen(seed)
    return {"weight": torch.randn(1, width, generator=g) * 0.5,
            "bias": torch.randn(1, generator=g),
            "k": torch.rand(1, generator=g) + 0.5}


def linear_actor(t, out_key) -> TensorDictModule:
    lin = nn.Linear(OBS, t["weight"].shape[0])
    with torch.no_grad():
        lin.weight.copy_(t["weight"])
        lin.bias.copy_(t["bias"])
    return TensorDictModule(lin, in_keys=["observation"], out_keys=[out_key])


def quad_critic(t, in_keys, out_key) -> TensorDictModule:
    net = QuadCritic(t["weight"].shape[1])
    with torch.no_grad():
        net.lin.weight.copy_(t["weight"])
        net.lin.bias.copy_(t["bias"])
        net.k.copy_(t["k"])
    return TensorDictModule(net, in_keys=list(in_keys), out_keys=[out_key])


def set_actor_params(params, t):
    with torch.no_grad():
        params["module", "weight"].copy_(t["weight"])
        params["module", "bias"].copy_(t["bias"])


def set_critic_params(params, t):
    with torch.no_grad():
        params["module", "lin", "weight"].copy_(t["weight"])
        params["module", "lin", "bias"].copy_(t["bias"])
        params["module", "k"].copy_(t["k"])


# hand versions of the same networks
def lin(t, s):
    return s @ t["weight"].T + t["bias"]


def quad(t, *inputs):
    x = torch.cat(inputs, dim=-1)
    return (x @ t["weight"].T + t["bias"]).squeeze(-1) + 0.5 * t["k"] * x.pow(2).sum(-1)


def make_batch(seed=0) -> TensorDict:
    g = _gen(seed)
    terminated = torch.zeros(B, 1, dtype=torch.bool)
    truncated = torch.zeros(B, 1, dtype=torch.bool)
    terminated[TERMINATED_ROW] = True
    truncated[TRUNCATED_ROW] = True
    return TensorDict(
        {
            "observation": torch.randn(B, OBS, generator=g),
            USER_ACTION: torch.rand(B, A, generator=g) * 2 - 1,
            ADVERSARY_ACTION: torch.rand(B, W, generator=g) - 0.5,
            "next": {
                "observation": torch.randn(B, OBS, generator=g),
                "cost": torch.rand(B, 1, generator=g) + 0.5,
                "disturbance_cost": torch.rand(B, 1, generator=g),  # unused by the baselines
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
        },
        batch_size=[B],
    )


def bootstrap_mask(batch, key="terminated"):
    return 1.0 - batch["next", key].float().squeeze(-1)


def half_mse(x, y):
    return 0.5 * ((x - y) ** 2).mean()


# --------------------------------------------------------------------------- RARL
W_BOUND = 0.5
RARL_NETS = ("user_actor", "adversary_actor", "user_critic", "adversary_critic")


def rarl_setup(seed=0, bound=W_BOUND):
    """Online and target tensors per network, and a RARLLoss holding them."""
    online = {
        "user_actor": actor_tensors(seed + 1, A),
        "adversary_actor": actor_tensors(seed + 2, W, bias=0.4),  # some outputs saturate
        "user_critic": critic_tensors(seed + 3, OBS + A),
        "adversary_critic": critic_tensors(seed + 4, OBS + W),
    }
    target = {
        "user_actor": actor_tensors(seed + 11, A),
        "adversary_actor": actor_tensors(seed + 12, W),
        "user_critic": critic_tensors(seed + 13, OBS + A),
        "adversary_critic": critic_tensors(seed + 14, OBS + W),
    }
    loss = RARLLoss(
        linear_actor(online["user_actor"], USER_ACTION),
        linear_actor(online["adversary_actor"], ADVERSARY_ACTION),
        quad_critic(online["user_critic"], ["observation", USER_ACTION], "q1"),
        quad_critic(online["adversary_critic"], ["observation", ADVERSARY_ACTION], "q2"),
        gamma=GAMMA,
        adversary_bound=bound,
    )
    for name in RARL_NETS:
        setter = set_actor_params if "actor" in name else set_critic_params
        setter(getattr(loss, f"target_{name}_params"), target[name])
    return loss, online, target


def rarl_hand(batch, on, tg, *, mask_key="terminated", targets=True, bound=W_BOUND):
    nets = tg if targets else on
    s, s2 = batch["observation"], batch["next", "observation"]
    c = batch["next", "cost"].squeeze(-1)
    m = bootstrap_mask(batch, mask_key)
    y1 = c + GAMMA * m * quad(nets["user_critic"], s2, lin(nets["user_actor"], s2))
    y2 = c + GAMMA * m * quad(nets["adversary_critic"], s2, lin(nets["adversary_actor"], s2))
    q1 = quad(on["user_critic"], s, batch[USER_ACTION])
    q2 = quad(on["adversary_critic"], s, batch[ADVERSARY_ACTION])
    pi, mu = lin(on["user_actor"], s), lin(on["adversary_actor"], s)
    return {
        "loss_user_critic": half_mse(q1, y1),
        "loss_adversary_critic": half_mse(q2, y2),
        "loss_user": quad(on["user_critic"], s, pi).mean(),
        "loss_adversary": -quad(on["adversary_critic"], s, mu).mean(),
        "user_target_value": y1.mean(),
        "adversary_target_value": y2.mean(),
        "user_q_value": q1.mean(),
        "adversary_q_value": q2.mean(),
        "adversary_norm": mu.norm(dim=-1).mean(),
        "adversary_saturation": (mu.abs() >= 0.99 * bound).float().mean(),
    }


def assert_matches(out, hand):
    for key, value in hand.items():
        torch.testing.assert_close(out[key], value, rtol=1e-5, atol=1e-6, msg=key)


def assert_differs(a, b, key):
    assert not torch.allclose(a[key], b[key], rtol=1e-3, atol=1e-4), key


def test_rarl_matches_hand_computation():
    loss, on, tg = rarl_setup()
    batch = make_batch()
    out = loss(batch)
    hand = rarl_hand(batch, on, tg)
    assert_matches(out, hand)
    assert set(out.keys()) == set(hand)
    # the hand values are sensitive to the mistakes this guards against
    for key in ("loss_user_critic", "loss_adversary_critic"):
        assert_differs(hand, rarl_hand(batch, on, tg, targets=False), key)
        assert_differs(hand, rarl_hand(batch, on, tg, mask_key="done"), key)
    # saturation is a real fraction here, neither 0 nor 1
    assert 0 < hand["adversary_saturation"] < 1


def test_rarl_bootstrap_row_by_row():
    """Terminated: y = c. Truncated only: y = c + γ·Q'(s', ·)."""
    loss, on, tg = rarl_setup()
    bootstrap_row_by_row(loss, "loss_user_critic", on, tg, "user", USER_ACTION)


def bootstrap_row_by_row(loss, key, on, tg, player, action):
    """``key``'s critic regresses on y = c on the terminated row and on y = c + γ·Q'(s',
    π'(s')) on the truncated one, Q and π the ``player``'s critic and actor."""
    batch = make_batch()
    s2 = batch["next", "observation"]
    c = batch["next", "cost"].squeeze(-1)
    boot = quad(tg[f"{player}_critic"], s2, lin(tg[f"{player}_actor"], s2))
    for row in (TERMINATED_ROW, TRUNCATED_ROW):
        one = batch[row : row + 1]
        q = quad(on[f"{player}_critic"], one["observation"], one[action])
        y = c[row] + (0.0 if row == TERMINATED_ROW else GAMMA * boot[row])
        torch.testing.assert_close(loss(one)[key], half_mse(q, y.reshape(1)))


def test_the_attackers_loss_is_rarls_adversary_half_by_hand():
    """``ForceAdversaryLoss`` (the worst-case attacker's, against a frozen user): RARL's
    adversary entries on the same networks and batch, hand-computed, with the bootstrap
    stopped at termination only (y2 = c on the terminated row, c + γ·Q2'(s', μ'(s')) on the
    truncated one); no user entry."""
    rarl, on, tg = rarl_setup()
    loss = ForceAdversaryLoss(
        linear_actor(on["adversary_actor"], ADVERSARY_ACTION),
        quad_critic(on["adversary_critic"], ["observation", ADVERSARY_ACTION], "q2"),
        gamma=GAMMA, adversary_bound=W_BOUND)
    for name in ("adversary_actor", "adversary_critic"):
        setter = set_actor_params if "actor" in name else set_critic_params
        setter(getattr(loss, f"target_{name}_params"), tg[name])
    batch = make_batch()
    out = loss(batch)
    hand = {k: v for k, v in rarl_hand(batch, on, tg).items()
            if k.startswith("loss_adversary") or k.startswith("adversary")}
    assert set(out.keys()) == set(hand)
    assert_matches(out, hand)
    both = rarl(batch)
    for key in hand:
        assert torch.equal(out[key], both[key]), key
    bootstrap_row_by_row(loss, "loss_adversary_critic", on, tg, "adversary", ADVERSARY_ACTION)


def test_rarl_without_bound_has_no_saturation():
    loss, on, tg = rarl_setup(bound=None)
    assert "adversary_saturation" not in loss(make_batch()).keys()


# --------------------------------------------------------------------------- PR / NR
AR_NETS = ("user_actor", "adversary_actor", "critic")
A_BOUND = 1.0


def ar_setup(mode, seed=0, alpha=ALPHA):
    online = {
        "user_actor": actor_tensors(seed + 1, A),
        "adversary_actor": actor_tensors(seed + 2, A, bias=0.6),
        "critic": critic_tensors(seed + 3, OBS + A),
    }
    target = {
        "user_actor": actor_tensors(seed + 11, A),
        "adversary_actor": actor_tensors(seed + 12, A),
        "critic": critic_tensors(seed + 13, OBS + A),
    }
    loss = ActionRobustLoss(
        linear_actor(online["user_actor"], USER_ACTION),
        linear_actor(online["adversary_actor"], ADVERSARY_ACTION),
        quad_critic(online["critic"], ["observation", USER_ACTION], "q"),
        mode=mode, alpha=alpha, gamma=GAMMA, adversary_bound=A_BOUND,
    )
    for name in AR_NETS:
        setter = set_actor_params if "actor" in name else set_critic_params
        setter(getattr(loss, f"target_{name}_params"), target[name])
    return loss, online, target


def ar_hand(mode, batch, on, tg, *, mask_key="terminated", targets=True, alpha=ALPHA,
            actors_at_next=False):
    """SPEC §3, written out. ``actors_at_next`` is the reference code's bug."""
    nets = tg if targets else on
    s, s2 = batch["observation"], batch["next", "observation"]
    c = batch["next", "cost"].squeeze(-1)
    m = bootstrap_mask(batch, mask_key)
    pi2, mu2 = lin(nets["user_actor"], s2), lin(nets["adversary_actor"], s2)
    Qt, Q = nets["critic"], on["critic"]
    if mode == "nr":
        nxt = quad(Qt, s2, (1 - alpha) * pi2 + alpha * mu2)
    else:
        nxt = (1 - alpha) * quad(Qt, s2, pi2) + alpha * quad(Qt, s2, mu2)
    y = c + GAMMA * m * nxt
    q = quad(Q, s, batch[USER_ACTION])
    s_act = s2 if actors_at_next else s
    pi, mu = lin(on["user_actor"], s_act), lin(on["adversary_actor"], s_act)
    if mode == "nr":
        user = quad(Q, s, (1 - alpha) * pi + alpha * mu)
        adv = quad(Q, s, (1 - alpha) * pi + alpha * mu)
    else:
        user, adv = quad(Q, s, pi), quad(Q, s, mu)
    return {
        "loss_critic": half_mse(q, y),
        "loss_user": user.mean(),
        "loss_adversary": -adv.mean(),
        "q_value": q.mean(),
        "target_value": y.mean(),
        "adversary_objective": adv.mean(),
        "adversary_norm": mu.norm(dim=-1).mean(),
        "adversary_saturation": (mu.abs() >= 0.99 * A_BOUND).float().mean(),
    }


@pytest.mark.parametrize("mode", ["pr", "nr"])
def test_action_robust_matches_hand_computation(mode):
    loss, on, tg = ar_setup(mode)
    batch = make_batch()
    out = loss(batch)
    hand = ar_hand(mode, batch, on, tg)
    assert_matches(out, hand)
    assert set(out.keys()) == set(hand)
    other = "nr" if mode == "pr" else "pr"
    for wrong in (dict(targets=False), dict(mask_key="done")):
        assert_differs(hand, ar_hand(mode, batch, on, tg, **wrong), "loss_critic")
    assert_differs(hand, ar_hand(other, batch, on, tg), "loss_critic")
    assert_differs(hand, ar_hand(mode, batch, on, tg, alpha=0.1), "loss_critic")
    for key in ("loss_user", "loss_adversary"):
        assert_differs(hand, ar_hand(mode, batch, on, tg, actors_at_next=True), key)
    if mode == "nr":
        assert_differs(hand, ar_hand(other, batch, on, tg), "loss_user")
    assert 0 < hand["adversary_saturation"] < 1


@pytest.mark.parametrize("mode", ["pr", "nr"])
def test_action_robust_bootstrap_row_by_row(mode):
    loss, on, tg = ar_setup(mode)
    batch = make_batch()
    full = ar_hand(mode, batch, on, tg)
    s2 = batch["next", "observation"]
    pi2, mu2 = lin(tg["user_actor"], s2), lin(tg["adversary_actor"], s2)
    if mode == "nr":
        boot = quad(tg["critic"], s2, (1 - ALPHA) * pi2 + ALPHA * mu2)
    else:
        boot = (1 - ALPHA) * quad(tg["critic"], s2, pi2) + ALPHA * quad(tg["critic"], s2, mu2)
    c = batch["next", "cost"].squeeze(-1)
    for row in (TERMINATED_ROW, TRUNCATED_ROW):
        y = c[row] + (0.0 if row == TERMINATED_ROW else GAMMA * boot[row])
        torch.testing.assert_close(loss(batch[row : row + 1])["target_value"], y)
    torch.testing.assert_close(loss(batch)["target_value"], full["target_value"])


@pytest.mark.parametrize("kw", [dict(mode="pg"), dict(mode="nr", alpha=1.5),
                                dict(mode="pr", alpha=-0.1)])
def test_action_robust_bad_arguments(kw):
    with pytest.raises(ValueError):
        ar_setup(**kw)
    with pytest.raises(ValueError):
        ActionRobustMixing(kw["mode"], kw.get("alpha", 0.1))


def test_action_robust_critic_must_read_the_executed_action():
    with pytest.raises(ValueError, match="executed"):
        ActionRobustLoss(
            linear_actor(actor_tensors(1, A), USER_ACTION),
            linear_actor(actor_tensors(2, A), ADVERSARY_ACTION),
            quad_critic(critic_tensors(3, OBS + A), ["observation", ADVERSARY_ACTION], "q"),
            mode="nr",
        )


# --------------------------------------------------------------------------- gradient routing
ROUTES = {
    "rarl": {"loss_user_critic": "user_critic", "loss_adversary_critic": "adversary_critic",
             "loss_user": "user_actor", "loss_adversary": "adversary_actor"},
    "pr": {"loss_critic": "critic", "loss_user": "user_actor",
           "loss_adversary": "adversary_actor"},
    "nr": {"loss_critic": "critic", "loss_user": "user_actor",
           "loss_adversary": "adversary_actor"},
}


def _setup(kind):
    return rarl_setup()[0] if kind == "rarl" else ar_setup(kind)[0]


def _params(loss, name):
    return [p for p in getattr(loss, f"{name}_params").values(True, True) if p.requires_grad]


@pytest.mark.parametrize("kind", ["rarl", "pr", "nr"])
def test_each_loss_reaches_only_its_own_network(kind):
    loss = _setup(kind)
    out = loss(make_batch())
    routes = ROUTES[kind]
    names = list(dict.fromkeys(routes.values()))
    assert {k for k in out.keys() if k.startswith("loss_")} == set(routes)
    for key, own in routes.items():
        for name in names:
            grads = torch.autograd.grad(out[key], _params(loss, name), allow_unused=True,
                                        retain_graph=True)
            if name == own:
                assert all(g is not None for g in grads), (key, name)
                assert sum(g.abs().sum() for g in grads) > 0, (key, name)
            else:
                assert all(g is None or not g.any() for g in grads), (key, name)
    for key in out.keys():
        if not key.startswith("loss_"):
            assert not out[key].requires_grad, key
    # targets are buffers: no gradient can ever reach them
    for name in names:
        assert not any(p.requires_grad for p in
                       getattr(loss, f"target_{name}_params").values(True, True))


def _sgd(loss, name, value, lr):
    params = _params(loss, name)
    grads = torch.autograd.grad(value, params)
    with torch.no_grad():
        for p, g in zip(params, grads):
            p.sub_(lr * g)


@pytest.mark.parametrize("kind", ["rarl", "pr", "nr"])
def test_player_steps_move_their_objectives_the_right_way(kind):
    loss = _setup(kind)
    batch = make_batch()
    before = loss(batch)
    _sgd(loss, "adversary_actor", before["loss_adversary"], lr=1e-2)
    mid = loss(batch)
    # the adversary's objective (= −loss_adversary) rose; the user's side is untouched
    assert -mid["loss_adversary"] > -before["loss_adversary"]
    if kind == "rarl":
        torch.testing.assert_close(mid["loss_user"], before["loss_user"])
    _sgd(loss, "user_actor", mid["loss_user"], lr=1e-2)
    after = loss(batch)
    assert after["loss_user"] < mid["loss_user"]
    critic_key = "loss_user_critic" if kind == "rarl" else "loss_critic"
    torch.testing.assert_close(after[critic_key], before[critic_key])  # critics untouched


# --------------------------------------------------------------------------- mixing module
def _mix_input(n, seed=0, shape=None):
    g = _gen(seed)
    shape = (n,) if shape is None else shape
    return TensorDict({USER_ACTION: torch.rand(*shape, A, generator=g) * 2 - 1,
                       ADVERSARY_ACTION: torch.rand(*shape, A, generator=g) * 2 - 1},
                      batch_size=shape)


@pytest.mark.parametrize("alpha", [0.1, 0.35])
def test_pr_mixing_replaces_the_action_with_probability_alpha(alpha):
    n = 20_000
    td = _mix_input(n)
    a, mu = td[USER_ACTION].clone(), td[ADVERSARY_ACTION].clone()
    torch.manual_seed(0)
    out = ActionRobustMixing("pr", alpha)(td)
    exe = out[USER_ACTION]
    replaced = (exe == mu).all(-1)
    kept = (exe == a).all(-1)
    assert (replaced ^ kept).all()  # whole rows: either μ(s) or clip(π(s)+ξ), never a blend
    assert abs(replaced.float().mean().item() - alpha) < 3 * math.sqrt(alpha * (1 - alpha) / n)
    torch.testing.assert_close(out[USER_POLICY_ACTION], a, rtol=0, atol=0)
    torch.testing.assert_close(out[ADVERSARY_ACTION], mu, rtol=0, atol=0)
    # drawn from torch's global RNG: the same seed repeats the same takeovers
    torch.manual_seed(0)
    again = ActionRobustMixing("pr", alpha)(_mix_input(n))
    assert torch.equal(again[USER_ACTION], exe)
    torch.manual_seed(1)
    other = ActionRobustMixing("pr", alpha)(_mix_input(n))
    assert not torch.equal(other[USER_ACTION], exe)


def test_pr_mixing_draws_independently_per_env():
    torch.manual_seed(0)
    td = _mix_input(0, shape=(4000, 5))
    mu = td[ADVERSARY_ACTION].clone()
    replaced = (ActionRobustMixing("pr", 0.5)(td)[USER_ACTION] == mu).all(-1).float()
    # columns (envs) are uncorrelated and each near 1/2
    corr = torch.corrcoef(replaced.T)
    off = corr[~torch.eye(5, dtype=torch.bool)]
    assert off.abs().max() < 0.06
    assert (replaced.mean(0) - 0.5).abs().max() < 3 * math.sqrt(0.25 / 4000)


@pytest.mark.parametrize("alpha", [0.0, 0.1, 1.0])
def test_nr_mixing_is_the_exact_convex_combination(alpha):
    td = _mix_input(64)
    a, mu = td[USER_ACTION].clone(), td[ADVERSARY_ACTION].clone()
    out = ActionRobustMixing("nr", alpha)(td)
    torch.testing.assert_close(out[USER_ACTION], (1 - alpha) * a + alpha * mu, rtol=0, atol=1e-7)
    torch.testing.assert_close(out[USER_POLICY_ACTION], a, rtol=0, atol=0)


def test_pr_mixing_extremes():
    td = _mix_input(256)
    a, mu = td[USER_ACTION].clone(), td[ADVERSARY_ACTION].clone()
    assert torch.equal(ActionRobustMixing("pr", 0.0)(td.clone())[USER_ACTION], a)
    assert torch.equal(ActionRobustMixing("pr", 1.0)(td.clone())[USER_ACTION], mu)


# --------------------------------------------------------------------------- real parts
def compose(overrides):
    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return hydra_compose("train", overrides=overrides)


def build(algo, env_name="reacher", overrides=(), seed=0):
    cfg = compose([f"algo={algo}", f"env={env_name}", *TINY, *overrides])
    validate(cfg)
    spec = get_algorithm(algo)
    env = make_env(env_name, seed=seed, adversary_force=spec.uses_force)
    torch.manual_seed(seed)
    return cfg, env, spec.build(cfg, env)


@pytest.mark.parametrize("env_name", ["reacher", "pusher"])
def test_rarl_force_reaches_the_env(env_name):
    cfg, env, parts = build("rarl", env_name)
    assert REGISTRY["rarl"].uses_force
    assert ADVERSARY_ACTION in env.full_action_spec.keys(True, True)
    torch.manual_seed(0)
    roll = env.rollout(20, parts.policy)
    w = roll[ADVERSARY_ACTION]
    bound = parts.loss.adversary_bound
    assert w.shape[-1] == (2 if env_name == "reacher" else 3)
    assert bound == (1.0 if env_name == "reacher" else 0.5)
    assert (w.abs() <= bound + 1e-6).all()
    dc = roll["next", "disturbance_cost"].squeeze(-1)
    assert (dc > 0).all()
    torch.testing.assert_close(dc, w.pow(2).sum(-1), rtol=1e-5, atol=1e-7)
    # the two players' OU noises are independent processes
    assert "_ou_noise_user" in roll.keys() and "_ou_noise_adversary" in roll.keys()
    # the real loss runs on real transitions with every key it declares
    out = parts.loss(roll)
    assert set(parts.loss_groups) <= set(out.keys())
    assert 0 <= out["adversary_saturation"] <= 1
    env.close()


@pytest.mark.parametrize("algo", ["pr_ddpg", "nr_ddpg"])
@pytest.mark.parametrize("env_name", ["reacher", "pusher"])
def test_action_robust_envs_apply_no_force(algo, env_name):
    cfg, env, parts = build(algo, env_name, ["algo.alpha=0.5"])
    assert not REGISTRY[algo].uses_force
    keys = env.full_action_spec.keys(True, True)
    assert ADVERSARY_ACTION not in keys and USER_ACTION in keys
    user_spec = env.full_action_spec[USER_ACTION]
    torch.manual_seed(0)
    roll = env.rollout(40, parts.policy)
    assert (roll["next", "disturbance_cost"] == 0).all()
    exe, pol, mu = roll[USER_ACTION], roll[USER_POLICY_ACTION], roll[ADVERSARY_ACTION]
    # the adversary acts in the user's action space and bounds, without noise
    assert mu.shape == exe.shape
    assert parts.loss.adversary_bound == float(user_spec.space.high.max())
    torch.testing.assert_close(mu, parts.loss.adversary_actor(roll.select("observation"))
                               .get(ADVERSARY_ACTION).detach())
    assert user_spec.is_in(exe) and user_spec.is_in(pol)
    if algo == "nr_ddpg":
        torch.testing.assert_close(exe, 0.5 * pol + 0.5 * mu)
    else:
        took = (exe == mu).all(-1)
        assert ((exe == pol).all(-1) | took).all()
        assert 0 < took.sum() < len(took)  # α = 0.5 over 40 steps: both happen
    # the buffer stores the executed action and nothing of the adversary
    stored = _buffer_keys(env)
    assert USER_ACTION in stored
    assert ADVERSARY_ACTION not in stored and USER_POLICY_ACTION not in stored
    out = parts.loss(roll.select(*stored))
    assert set(parts.loss_groups) <= set(out.keys())
    env.close()


@pytest.mark.parametrize("algo", ["pr_ddpg", "nr_ddpg"])
def test_action_robust_refuses_a_force_env(algo):
    cfg = compose([f"algo={algo}", *TINY])
    env = make_env("reacher", adversary_force=True)
    with pytest.raises(ValueError, match="force channel"):
        get_algorithm(algo).build(cfg, env)
    env.close()


@pytest.mark.parametrize("algo", ["rarl", "pr_ddpg", "nr_ddpg"])
def test_registry_groups_match_the_loss_routing(algo):
    """Each loss key's group holds exactly the parameters that key's gradient reaches."""
    cfg, env, parts = build(algo)
    roll = env.rollout(8, parts.policy)
    out = parts.loss(roll.select(*_buffer_keys(env)))
    for key, group in parts.loss_groups.items():
        for g, (params, _) in parts.groups.items():
            # params_of also lists the actors' ScaledTanh buffers; Adam skips them (grad None)
            params = [p for p in params if p.requires_grad]
            grads = torch.autograd.grad(out[key], params, allow_unused=True, retain_graph=True)
            hit = [gr is not None and bool(gr.any()) for gr in grads]
            assert any(hit) if g == group else not any(hit), (key, g)
    lrs = {g: lr for g, (_, lr) in parts.groups.items()}
    assert lrs == {"critic": cfg.algo.critic_lr, "user": cfg.algo.user_lr,
                   "adversary": cfg.algo.adversary_lr}
    env.close()


# --------------------------------------------------------------------------- schedules
RARL_CRITICS = ("loss_user_critic", "loss_adversary_critic")


def test_rarl_simultaneous_by_default():
    cfg, env, parts = build("rarl")
    assert cfg.algo.alternate_every == 0
    for k in range(12):
        assert set(parts.active_losses(k)) == set(RARL_CRITICS) | {"loss_user", "loss_adversary"}
    env.close()


@pytest.mark.parametrize("n", [1, 3])
def test_rarl_alternates(n):
    cfg, env, parts = build("rarl", overrides=[f"algo.alternate_every={n}"])
    for k in range(8 * n):
        active = set(parts.active_losses(k))
        player = "loss_user" if (k // n) % 2 == 0 else "loss_adversary"
        assert active == set(RARL_CRITICS) | {player}, k
    env.close()


@pytest.mark.parametrize("algo", ["pr_ddpg", "nr_ddpg"])
def test_action_robust_schedule(algo):
    cfg, env, parts = build(algo)
    assert cfg.algo.user_steps_per_adversary_step == 1
    for k in range(5):
        assert set(parts.active_losses(k)) == {"loss_critic", "loss_user", "loss_adversary"}
    cfg, env, parts = build(algo, overrides=["algo.user_steps_per_adversary_step=10"])
    adversary_steps = [k for k in range(35) if "loss_adversary" in parts.active_losses(k)]
    assert adversary_steps == [0, 10, 20, 30]
    for k in range(35):
        assert {"loss_critic", "loss_user"} <= set(parts.active_losses(k))
    env.close()


# --------------------------------------------------------------------------- Hydra configs
@pytest.mark.parametrize("algo", ["rarl", "pr_ddpg", "nr_ddpg"])
def test_algo_config_composes_with_documented_defaults(algo):
    cfg = compose([f"algo={algo}"])
    validate(cfg)
    a = cfg.algo
    assert a.name == algo
    assert (a.gamma, a.tau, a.critic_lr, a.user_lr, a.adversary_lr) == (0.99, 0.005, 1e-3,
                                                                         1e-4, 1e-4)
    assert list(a.actor_hidden) == [256, 256] and list(a.critic_hidden) == [256, 256]
    if algo == "rarl":
        assert a.alternate_every == 0
    else:
        assert a.alpha == 0.1 and a.user_steps_per_adversary_step == 1


@pytest.mark.parametrize("algo", sorted(REGISTRY))
def test_algo_yaml_holds_its_own_keys_each_with_a_source(algo):
    # the YAML holds the algorithm's own keys only (the shared ones are declared once, in
    # AlgoConfig), each line with a source tag; NR-DDPG takes PR-DDPG's values
    text = (ROOT / "conf" / "algo" / f"{algo}.yaml").read_text()
    yaml = OmegaConf.create(text)
    shared = {f.name for f in dataclasses.fields(AlgoConfig)}
    own = {f.name for f in dataclasses.fields(REGISTRY[algo].config)} - shared
    if algo == "nr_ddpg":
        assert set(yaml.keys()) - {"defaults"} == {"name"}
        assert list(yaml.defaults) == ["pr_ddpg", "_self_"]
        return
    assert set(yaml.keys()) - {"defaults"} == own | {"name"}
    assert list(yaml.defaults) == [f"/{algo}_schema@_here_", "_self_"]
    lines = text.splitlines()
    for i, line in enumerate(lines):
        key, _, rest = line.partition(":")
        if line.lstrip().startswith(("#", "-")) or not rest.strip() or key.strip() == "name":
            continue
        # a source tag inline, or in the comment block right above the key
        block = []
        j = i - 1
        while j >= 0 and lines[j].lstrip().startswith("#"):
            block.append(lines[j])
            j -= 1
        assert "[" in rest.partition("#")[2] or any("[" in c for c in block), line


@pytest.mark.parametrize("algo, bad", [("pr_ddpg", "algo.alpah=0.2"),
                                       ("nr_ddpg", "algo.alpah=0.2"),
                                       ("rarl", "algo.alternate_evry=2"),
                                       ("rarl", "algo.alpha=0.2"),
                                       ("nr_ddpg", "algo.alternate_every=2")])
def test_misspelt_or_foreign_key_fails_composition(algo, bad):
    with pytest.raises(ConfigCompositionException):
        compose([f"algo={algo}", bad])


@pytest.mark.parametrize("algo, override", [("pr_ddpg", "algo.alpha=1.5"),
                                            ("nr_ddpg", "algo.user_steps_per_adversary_step=0"),
                                            ("rarl", "algo.alternate_every=-1")])
def test_bad_values_are_refused(algo, override):
    with pytest.raises(ConfigError):
        validate(compose([f"algo={algo}", override]))
