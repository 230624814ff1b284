"""The DDPG and MMDDPG losses (SPEC §1, §3) against independent hand computations.

Networks are the project's own ``make_actor`` / ``make_critic`` at tiny sizes with fixed seeds;
every expected value is recomputed here in plain torch (``x @ W.T + b``, tanh / ReLU, the
affine tanh squash onto the player's bounds) from the loss's online and *target* parameter
tensordicts, with the targets perturbed so that a loss that bootstraps through the online
networks fails. The batch holds a terminated transition (no bootstrap) and a truncated-only
one (``done`` and ``truncated`` but not ``terminated``: it must still bootstrap).

Gradient routing is checked with ``torch.autograd.grad`` per parameter group; the integration
tests build the real parts through Hydra and the algorithm registry and take one Adam step
with the trainer's optimiser and one ``SoftUpdate`` step. Everything runs on CPU in seconds.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import SoftUpdate
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value import TD0Estimator, TD1Estimator, TDLambdaEstimator

from mmddpg_rl.envs import ADVERSARY_ACTION, USER_ACTION
from mmddpg_rl.models import make_actor, make_critic
from mmddpg_rl.objectives import DDPGCostLoss, FractionalMinimaxLoss

B, OBS, A, W = 6, 3, 2, 2
A_BOUND, W_BOUND = 1.0, 0.5
HIDDEN = (5, 4)
GAMMA = 0.9  # deliberately not the 0.99 default
TERMINATED_ROW, TRUNCATED_ROW = 1, 3
MM_NETS = ("user_actor", "adversary_actor", "cost_critic", "disturbance_critic")
DDPG_NETS = ("user_actor", "critic")


# --------------------------------------------------------------------------- hand-written nets
def _path_key(path: str):
    return tuple((0, int(p)) if p.isdigit() else (1, p) for p in path.split("."))


def linear_layers(params: TensorDictBase) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The (weight, bias) pairs of a parameter tensordict, in layer order."""
    flat = params.flatten_keys(".")
    weights = sorted((k for k in flat.keys() if k.endswith(".weight")), key=_path_key)
    return [(flat[k], flat[k[: -len("weight")] + "bias"]) for k in weights]


def mlp(params: TensorDictBase, x: torch.Tensor, act) -> torch.Tensor:
    layers = linear_layers(params)
    for i, (w, b) in enumerate(layers):
        x = x @ w.T + b
        if i < len(layers) - 1:
            x = act(x)
    return x


def actor_fn(params, s, bound):
    """SPEC §3: tanh hidden layers, output squashed by tanh and scaled to ±bound."""
    return bound * torch.tanh(mlp(params, s, torch.tanh))


def critic_fn(params, *inputs):
    return mlp(params, torch.cat(inputs, dim=-1), torch.relu).squeeze(-1)


def last_linear(module: nn.Module) -> nn.Linear:
    return [m for m in module.modules() if isinstance(m, nn.Linear)][-1]


def trainable(params: TensorDictBase) -> list[torch.Tensor]:
    return [p for p in params.values(True, True) if p.requires_grad]


def grads(out: torch.Tensor, params: list[torch.Tensor]) -> list[torch.Tensor | None]:
    return list(torch.autograd.grad(out, params, allow_unused=True, retain_graph=True))


def assert_no_grad(out: torch.Tensor, params: list[torch.Tensor], what: str) -> None:
    for g in grads(out, params):
        assert g is None or torch.count_nonzero(g) == 0, what


def assert_grads_equal(out: torch.Tensor, hand: torch.Tensor, params: list[torch.Tensor]):
    got, want = grads(out, params), grads(hand, params)
    assert any(w is not None and torch.count_nonzero(w) > 0 for w in want)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-7)


def perturb_targets(loss, names, seed=7, scale=0.3) -> None:
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name in names:
            tp = getattr(loss, f"target_{name}_params")
            for key, v in tp.items(True, True):
                if key[-1] in ("weight", "bias"):
                    v.add_(scale * torch.randn(v.shape, generator=gen))
            online = getattr(loss, f"{name}_params")
            assert any(not torch.equal(tp.get(k), online.get(k)) for k in tp.keys(True, True))


# --------------------------------------------------------------------------- the batch
def make_batch(seed: int = 0, *, done_all: bool = False) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    a = (torch.rand(B, A, generator=gen) * 2 - 1) * A_BOUND
    w = (torch.rand(B, W, generator=gen) * 2 - 1) * W_BOUND
    cost = torch.rand(B, 1, generator=gen) * 2
    terminated = torch.zeros(B, 1, dtype=torch.bool)
    truncated = torch.zeros(B, 1, dtype=torch.bool)
    terminated[TERMINATED_ROW] = True
    truncated[TRUNCATED_ROW] = True
    if done_all:
        truncated |= ~terminated
    return TensorDict(
        {
            "observation": torch.randn(B, OBS, generator=gen),
            "user": {"action": a},
            "adversary": {"action": w},
            "next": {
                "observation": torch.randn(B, OBS, generator=gen),
                "reward": -cost,
                "cost": cost,
                "disturbance_cost": w.pow(2).sum(-1, keepdim=True),
                "terminated": terminated,
                "truncated": truncated,
                "done": terminated | truncated,
            },
        },
        batch_size=[B],
    )


def not_terminated(batch) -> torch.Tensor:
    return (~batch["next", "terminated"]).float().squeeze(-1)


# --------------------------------------------------------------------------- the losses
def mm_loss(*, seed=0, q_bias=3.0, sat_bias=5.0, gamma=GAMMA, estimator=True, **kw):
    torch.manual_seed(seed)
    user = make_actor(OBS, -A_BOUND * torch.ones(A), A_BOUND * torch.ones(A), out_key=USER_ACTION,
                      hidden=HIDDEN, hidden_activation="tanh")
    adv = make_actor(OBS, -W_BOUND * torch.ones(W), W_BOUND * torch.ones(W),
                     out_key=ADVERSARY_ACTION, hidden=HIDDEN, hidden_activation="tanh")
    q1 = make_critic(["observation", USER_ACTION, ADVERSARY_ACTION], OBS + A + W,
                     out_key="cost_value", hidden=HIDDEN, hidden_activation="relu")
    q2 = make_critic(["observation", ADVERSARY_ACTION], OBS + W, out_key="disturbance_value",
                     hidden=HIDDEN, hidden_activation="relu")
    with torch.no_grad():
        for q in (q1, q2):
            last_linear(q).bias.fill_(q_bias)
        if sat_bias is not None:  # pin the adversary's first axis at its bound
            last_linear(adv).bias[0] = sat_bias
    kw.setdefault("adversary_bound", W_BOUND)
    loss = FractionalMinimaxLoss(user, adv, q1, q2, gamma=0.99, **kw)
    perturb_targets(loss, MM_NETS)
    if estimator:
        loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss


def ddpg_loss(*, seed=0, q_bias=2.0, gamma=GAMMA, estimator=True):
    torch.manual_seed(seed)
    actor = make_actor(OBS, -A_BOUND * torch.ones(A), A_BOUND * torch.ones(A), out_key=USER_ACTION,
                       hidden=HIDDEN, hidden_activation="tanh")
    critic = make_critic(["observation", USER_ACTION], OBS + A, out_key="state_action_value",
                         hidden=HIDDEN, hidden_activation="relu")
    with torch.no_grad():
        last_linear(critic).bias.fill_(q_bias)
    loss = DDPGCostLoss(actor, critic, gamma=0.99)
    perturb_targets(loss, DDPG_NETS)
    if estimator:
        loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss


def mm_hand(loss, batch, *, gamma=GAMMA, eps=1e-6, floor=0.0):
    """Every MMDDPG quantity, written out from SPEC §3."""
    P = {n: getattr(loss, f"{n}_params") for n in MM_NETS}
    T = {n: getattr(loss, f"target_{n}_params") for n in MM_NETS}
    s, a, w = batch["observation"], batch["user", "action"], batch["adversary", "action"]
    s2 = batch["next", "observation"]
    with torch.no_grad():
        pi2 = actor_fn(T["user_actor"], s2, A_BOUND)
        mu2 = actor_fn(T["adversary_actor"], s2, W_BOUND)
        y1 = batch["next", "cost"].squeeze(-1) + gamma * not_terminated(batch) * critic_fn(
            T["cost_critic"], s2, pi2, mu2)
        y2 = batch["next", "disturbance_cost"].squeeze(-1) + gamma * not_terminated(
            batch) * critic_fn(T["disturbance_critic"], s2, mu2)
    q1 = critic_fn(P["cost_critic"], s, a, w)
    q2 = critic_fn(P["disturbance_critic"], s, w)
    m1, m2 = q1.detach().mean(), q2.detach().mean()
    delta1 = floor * batch["next", "cost"].mean() / (1 - gamma)
    delta2 = floor * batch["next", "disturbance_cost"].mean() / (1 - gamma)
    d1 = torch.maximum(m1, delta1) + eps
    d2 = torch.maximum(m2, delta2) + eps
    pi = actor_fn(P["user_actor"], s, A_BOUND)
    mu = actor_fn(P["adversary_actor"], s, W_BOUND)
    q1_pm = critic_fn(P["cost_critic"], s, pi, mu)
    q2_m = critic_fn(P["disturbance_critic"], s, mu)
    objective = (q1_pm / d1 - q2_m / d2).mean()
    return dict(
        y1=y1, y2=y2, q1=q1, q2=q2, M1=m1, M2=m2, D1=d1, D2=d2, pi=pi, mu=mu, q1_pm=q1_pm,
        loss_cost_critic=0.5 * ((y1 - q1) ** 2).mean(),
        loss_disturbance_critic=0.5 * ((y2 - q2) ** 2).mean(),
        loss_user=q1_pm.mean() / d1,
        loss_adversary=-objective,
        objective=objective,
        M1_nonpositive=(m1 <= 0).float(),
        M2_nonpositive=(m2 <= 0).float(),
        adversary_norm=torch.linalg.vector_norm(mu, dim=-1).mean(),
        adversary_saturation=(mu.abs() >= 0.99 * W_BOUND).float().mean(),
    )


def ddpg_hand(loss, batch, *, gamma=GAMMA):
    s, a, s2 = batch["observation"], batch["user", "action"], batch["next", "observation"]
    with torch.no_grad():
        pi2 = actor_fn(loss.target_user_actor_params, s2, A_BOUND)
        y = batch["next", "cost"].squeeze(-1) + gamma * not_terminated(batch) * critic_fn(
            loss.target_critic_params, s2, pi2)
    q = critic_fn(loss.critic_params, s, a)
    q_pi = critic_fn(loss.critic_params, s, actor_fn(loss.user_actor_params, s, A_BOUND))
    return dict(y=y, loss_critic=0.5 * ((y - q) ** 2).mean(), loss_user=q_pi.mean(),
                q_value=q.detach().mean(), target_value=y.mean())


# =========================================================================== MMDDPG values
MM_KEYS = ("loss_cost_critic", "loss_disturbance_critic", "loss_user", "loss_adversary", "M1",
           "M2", "M1_nonpositive", "M2_nonpositive", "objective", "adversary_norm", "adversary_saturation")


def test_hand_networks_match_the_modules():
    """The hand-written forward is the modules' forward (guards the reference itself)."""
    loss, batch = mm_loss(), make_batch()
    td = loss.user_actor(batch.select("observation").clone())
    torch.testing.assert_close(td[USER_ACTION], actor_fn(loss.user_actor_params,
                                                         batch["observation"], A_BOUND))
    td = loss.cost_critic(batch.clone())
    torch.testing.assert_close(td["cost_value"].squeeze(-1), critic_fn(
        loss.cost_critic_params, batch["observation"], batch["user", "action"],
        batch["adversary", "action"]))


def test_mmddpg_outputs_match_hand_computation():
    loss, batch = mm_loss(), make_batch()
    before = batch.clone()
    out = loss(batch)
    hand = mm_hand(loss, batch)
    assert set(out.keys()) == set(MM_KEYS)
    for key in MM_KEYS:
        torch.testing.assert_close(out[key], hand[key], rtol=1e-5, atol=1e-6, msg=key)
    # the fixture is non-trivial: M > 0 (D = M + ε), half of the adversary axes saturated
    assert hand["M1"] > 0 and hand["M2"] > 0
    torch.testing.assert_close(hand["D1"], hand["M1"] + 1e-6)
    assert out["adversary_saturation"] == 0.5
    assert out["M1_nonpositive"] == 0
    # the loss reads the batch and leaves it untouched
    assert set(batch.keys(True, True)) == set(before.keys(True, True))
    assert (batch == before).all()


def test_mmddpg_floor_matches_hand_computation():
    """With a floor, a young critic's batch mean (here ≤ 0) is replaced by ρ·mean(c)/(1−γ)."""
    loss, batch = mm_loss(q_bias=-3.0, floor=0.1), make_batch()
    out, hand = loss(batch), mm_hand(loss, batch, floor=0.1)
    assert hand["M1"] <= 0 and out["M1_nonpositive"] == 1 and out["M1_floored"] == 1
    for key in ("loss_user", "loss_adversary", "objective"):
        torch.testing.assert_close(out[key], hand[key], rtol=1e-5, atol=1e-6, msg=key)
    torch.testing.assert_close(hand["D1"], 0.1 * batch["next", "cost"].mean() / (1 - GAMMA)
                               + 1e-6)
    # a critic above the floor is used as it is: D = M + ε, as without a floor
    loss, batch = mm_loss(q_bias=30.0, floor=0.1), make_batch()
    out, hand = loss(batch), mm_hand(loss, batch, floor=0.1)
    assert out["M1_floored"] == 0
    torch.testing.assert_close(hand["D1"], hand["M1"] + 1e-6)
    torch.testing.assert_close(out["loss_user"], hand["loss_user"], rtol=1e-5, atol=1e-6)


def _user_grad_norm(loss, batch) -> float:
    loss.zero_grad(set_to_none=True)
    loss.actor_losses(batch)["loss_user"].backward()
    return float(torch.linalg.vector_norm(torch.stack(
        [p.grad.norm() for p in loss.user_actor_params.values(True, True) if p.grad is not None])))


@pytest.mark.parametrize("m1_spike", [-1e-3, -0.5])  # M1 just below 0, and clearly below
def test_one_batch_with_m1_nonpositive_gives_no_outsized_user_step(m1_spike):
    """Shifting the cost critic's output by a constant leaves ∇θ Q1 unchanged, so the user's
    gradient on a batch whose M1 ≤ 0 should be of the order of the same batch's with M1 > 0.
    With the default normaliser (conf/algo/mmddpg.yaml) it is; with the literal ε = 1e-6 and
    no floor it is orders of magnitude larger (the failure of issue 14)."""
    from conftest import compose

    a = compose(["algo=mmddpg"]).algo
    batch = make_batch()

    def user_grad(eps, floor, m1_target=None):
        loss = mm_loss(q_bias=3.0, eps=eps, floor=floor)
        if m1_target is not None:
            with torch.no_grad():
                m1 = loss.actor_losses(batch)["M1"]
                loss.cost_critic_params.get(("module", "mlp", "4", "bias")).sub_(m1 - m1_target)
        return _user_grad_norm(loss, batch), float(loss.actor_losses(batch)["M1"])

    for eps, floor, literal in ((a.eps, a.floor, False), (1e-6, 0.0, True)):
        neighbour, m_pos = user_grad(eps, floor)
        spike, m_neg = user_grad(eps, floor, m1_spike)
        assert m_pos > 1 and m_neg <= 0
        ratio = spike / neighbour
        if literal:  # the literal reading does blow up: this test can fail
            assert ratio > 300, ratio
        else:  # less than two orders of magnitude (ε = 1e-3 gives ~3e3 here, ε = 1e-6 ~3e6)
            assert ratio < 100, (eps, floor, ratio)


def test_mmddpg_targets_bootstrap_through_truncation_not_termination():
    loss, batch = mm_loss(), make_batch()
    hand = mm_hand(loss, batch)
    c, dc = batch["next", "cost"].squeeze(-1), batch["next", "disturbance_cost"].squeeze(-1)
    # terminated: y is the stage cost alone
    torch.testing.assert_close(hand["y1"][TERMINATED_ROW], c[TERMINATED_ROW])
    torch.testing.assert_close(hand["y2"][TERMINATED_ROW], dc[TERMINATED_ROW])
    # truncated only: still bootstraps (y ≠ c), through the *target* nets and γ = 0.9
    assert batch["next", "done"][TRUNCATED_ROW] and not batch["next", "terminated"][TRUNCATED_ROW]
    assert (hand["y1"][TRUNCATED_ROW] - c[TRUNCATED_ROW]).abs() > 0.1
    # and the loss's critic losses use exactly these targets
    out = loss(batch)
    torch.testing.assert_close(out["loss_cost_critic"], hand["loss_cost_critic"])
    torch.testing.assert_close(out["loss_disturbance_critic"], hand["loss_disturbance_critic"])

    # a loss that bootstrapped through the online nets would be told apart: the targets differ
    online = {n: getattr(loss, f"{n}_params") for n in MM_NETS}
    s2 = batch["next", "observation"]
    with torch.no_grad():
        y1_online = c + GAMMA * not_terminated(batch) * critic_fn(
            online["cost_critic"], s2, actor_fn(online["user_actor"], s2, A_BOUND),
            actor_fn(online["adversary_actor"], s2, W_BOUND))
    assert (y1_online - hand["y1"]).abs().max() > 1e-2


def test_mmddpg_bootstrap_row_by_row():
    """y1 − c and y2 − ‖w‖² are γ·Q'(s', ·) on non-terminated rows, zero on terminated ones."""
    loss, batch = mm_loss(), make_batch()
    hand = mm_hand(loss, batch)
    s2 = batch["next", "observation"]
    with torch.no_grad():
        mu2 = actor_fn(loss.target_adversary_actor_params, s2, W_BOUND)
        q2n = critic_fn(loss.target_disturbance_critic_params, s2, mu2)
    boot = hand["y2"] - batch["next", "disturbance_cost"].squeeze(-1)
    for i in range(B):
        want = 0.0 if i == TERMINATED_ROW else GAMMA * q2n[i].item()
        assert boot[i].item() == pytest.approx(want, rel=1e-5, abs=1e-6), i


def test_no_saturation_key_without_bound():
    loss = mm_loss(adversary_bound=None)
    out = loss(make_batch())
    assert "adversary_saturation" not in out.keys()


@pytest.mark.parametrize("eps", [0.0, -1e-3])
def test_eps_must_be_positive(eps):
    with pytest.raises(ValueError, match="eps"):
        mm_loss(eps=eps)


def test_custom_eps_is_used():
    loss, batch = mm_loss(eps=0.25), make_batch()
    out, hand = loss(batch), mm_hand(loss, batch, eps=0.25)
    for key in ("loss_user", "loss_adversary", "objective"):
        torch.testing.assert_close(out[key], hand[key], msg=key)


# --------------------------------------------------------------------------- denominators
def test_denominator_is_eps_when_critics_are_negative():
    """M ≤ 0 ⇒ D = ε exactly; the paper's M + ε would flip the sign of the ratio."""
    eps = 1e-6
    loss, batch = mm_loss(q_bias=-5.0), make_batch()
    out, hand = loss(batch), mm_hand(loss, batch)
    assert hand["M1"] < 0 and hand["M2"] < 0 and (hand["q1_pm"] < 0).all()
    assert hand["D1"] == eps and hand["D2"] == eps
    torch.testing.assert_close(out["M1"], hand["M1"])
    assert out["M1_nonpositive"] == 1
    torch.testing.assert_close(out["loss_user"], hand["q1_pm"].mean() / eps, rtol=1e-5, atol=0)
    q2_m = critic_fn(loss.disturbance_critic_params, batch["observation"], hand["mu"])
    torch.testing.assert_close(out["loss_adversary"], -(hand["q1_pm"] / eps - q2_m / eps).mean(),
                               rtol=1e-5, atol=1e-3)
    # the sign of the user's loss is the sign of its Q1, not flipped by a negative denominator
    assert torch.sign(out["loss_user"]) == torch.sign(hand["q1_pm"].mean()) == -1
    # and its gradient points the way mean Q1 does (a positive multiple of it)
    theta = trainable(loss.user_actor_params)
    g_loss = torch.cat([g.flatten() for g in grads(out["loss_user"], theta)])
    g_q1 = torch.cat([g.flatten() for g in grads(hand["q1_pm"].mean(), theta)])
    torch.testing.assert_close(g_loss, g_q1 / eps, rtol=1e-4, atol=1e-3)


def test_abs_denominator_divides_by_the_size_of_a_negative_mean():
    """Locomotion costs (−reward < 0): ``denominator="abs"`` makes D1 = |M1| + ε, so the
    user's ratio keeps Q1's sign and scale-free size; D2 stays max(M2, 0) + ε."""
    eps = 0.5
    loss, batch = mm_loss(q_bias=-40.0, eps=eps, denominator="abs"), make_batch()
    out, hand = loss(batch), mm_hand(loss, batch, eps=eps)
    assert hand["M1"] < -10
    d1 = hand["M1"].abs() + eps
    torch.testing.assert_close(out["loss_user"], hand["q1_pm"].mean() / d1, rtol=1e-5, atol=0)
    q2_m = critic_fn(loss.disturbance_critic_params, batch["observation"], hand["mu"])
    d2 = hand["M2"].clamp_min(0) + eps
    torch.testing.assert_close(out["loss_adversary"], -(hand["q1_pm"] / d1 - q2_m / d2).mean(),
                               rtol=1e-5, atol=1e-5)
    assert abs(float(out["loss_user"])) < 2  # ≈ −1: the ratio, not −40 / ε
    # a positive mean: abs is the paper's rule exactly
    loss, batch = mm_loss(q_bias=3.0, eps=eps, denominator="abs"), make_batch()
    torch.testing.assert_close(loss(batch)["loss_user"],
                               mm_hand(loss, batch, eps=eps)["loss_user"], rtol=1e-6, atol=0)
    from mmddpg_rl.errors import ConfigError

    with pytest.raises(ConfigError, match="denominator='max'"):
        mm_loss(denominator="max")


def test_m1_nonpositive_flags_m1_only():
    loss, batch = mm_loss(q_bias=-5.0), make_batch()
    with torch.no_grad():  # Q2 positive again, Q1 stays negative
        last_linear(loss.disturbance_critic).bias.fill_(5.0)
    out, hand = loss(batch), mm_hand(loss, batch)
    assert hand["M1"] < 0 < hand["M2"]
    assert out["M1_nonpositive"] == 1
    torch.testing.assert_close(out["M2"], hand["M2"])
    torch.testing.assert_close(out["objective"], hand["objective"], rtol=1e-5, atol=1e-3)


# --------------------------------------------------------------------------- gradients
def test_mmddpg_gradient_routing():
    loss, batch = mm_loss(), make_batch()
    out, hand = loss(batch), mm_hand(loss, batch)
    theta = trainable(loss.user_actor_params)
    phi = trainable(loss.adversary_actor_params)
    psi1 = trainable(loss.cost_critic_params)
    psi2 = trainable(loss.disturbance_critic_params)
    critics, actors = psi1 + psi2, theta + phi

    # the players' entries are coupled (one pass of Q1): their sum, which the trainer steps,
    # descends Q1(s, π(s), sg μ(s))/D1 in θ and ascends the joint objective in φ
    assert loss.coupled == ("loss_user", "loss_adversary")
    players = out["loss_user"] + out["loss_adversary"]
    assert_grads_equal(players, hand["loss_user"], theta)
    assert_grads_equal(players, hand["loss_adversary"], phi)
    assert_no_grad(players, critics, "an actor loss reached a critic")
    # alone, loss_adversary holds π(s) fixed and reaches no critic
    assert_no_grad(out["loss_adversary"], theta, "loss_adversary reached the user")
    assert_no_grad(out["loss_adversary"], critics, "loss_adversary reached a critic")
    assert_no_grad(out["loss_user"], critics, "loss_user reached a critic")
    # critics: each TD loss trains its own critic only
    assert_grads_equal(out["loss_cost_critic"], hand["loss_cost_critic"], psi1)
    assert_grads_equal(out["loss_disturbance_critic"], hand["loss_disturbance_critic"], psi2)
    assert_no_grad(out["loss_cost_critic"], actors + psi2, "loss_cost_critic leaked")
    assert_no_grad(out["loss_disturbance_critic"], actors + psi1, "loss_disturbance_critic leaked")
    # target parameters are not trainable
    for name in MM_NETS:
        assert not trainable(getattr(loss, f"target_{name}_params"))
    # diagnostics carry no graph
    for key in ("M1", "M2", "objective", "adversary_norm", "adversary_saturation"):
        assert not out[key].requires_grad, key


def test_summed_losses_give_each_group_its_own_gradient():
    """The trainer sums the loss_* entries and backprops once: each group gets its own term
    (the players' term being their coupled sum: one pass of Q1)."""
    loss, batch = mm_loss(), make_batch()
    out = loss(batch)
    hand = mm_hand(loss, batch)
    groups = {"loss_user": trainable(loss.user_actor_params),
              "loss_adversary": trainable(loss.adversary_actor_params),
              "loss_cost_critic": trainable(loss.cost_critic_params),
              "loss_disturbance_critic": trainable(loss.disturbance_critic_params)}
    total = sum(out[k] for k in groups)
    for key, params in groups.items():
        own = hand[key] if key in loss.coupled else out[key]
        for g_sum, g_own in zip(grads(total, params), grads(own, params)):
            torch.testing.assert_close(g_sum, g_own, rtol=1e-5, atol=1e-7, msg=key)


def _sgd_step(loss_value, params, lr):
    opt = torch.optim.SGD(params, lr=lr)
    opt.zero_grad()
    loss_value.backward()
    opt.step()


def test_user_step_lowers_q1():
    loss, batch = mm_loss(sat_bias=None), make_batch()
    before = mm_hand(loss, batch)
    _sgd_step(loss(batch)["loss_user"], trainable(loss.user_actor_params), lr=0.05)
    after = mm_hand(loss, batch)
    torch.testing.assert_close(after["mu"], before["mu"])  # adversary untouched
    torch.testing.assert_close(after["q1"], before["q1"])  # critics untouched
    assert after["q1_pm"].mean() < before["q1_pm"].mean() - 1e-6


def test_adversary_step_raises_the_objective():
    loss, batch = mm_loss(sat_bias=None), make_batch()
    pi_before = mm_hand(loss, batch)["pi"].detach()
    before = loss(batch)
    # the adversary's gradient is the coupled players' sum's (one pass of Q1)
    _sgd_step(before["loss_user"] + before["loss_adversary"],
              trainable(loss.adversary_actor_params), lr=0.05)
    after_hand = mm_hand(loss, batch)
    after = loss(batch)
    torch.testing.assert_close(after_hand["pi"], pi_before)  # user untouched
    torch.testing.assert_close(after["M1"], before["M1"])  # critics untouched: same D
    assert after["objective"] > before["objective"] + 1e-6
    torch.testing.assert_close(after["objective"], after_hand["objective"])


# --------------------------------------------------------------------------- value estimators
def test_td0_is_the_default_with_the_constructor_gamma():
    loss, batch = mm_loss(estimator=False), make_batch()  # built with gamma=0.99
    out = loss(batch)
    assert loss.default_value_estimator == ValueEstimators.TD0
    assert isinstance(loss._value_estimator, TD0Estimator)
    hand = mm_hand(loss, batch, gamma=0.99)
    torch.testing.assert_close(out["loss_cost_critic"], hand["loss_cost_critic"])
    torch.testing.assert_close(out["loss_disturbance_critic"], hand["loss_disturbance_critic"])


def test_make_value_estimator_sets_gamma_for_both_streams():
    loss, batch = mm_loss(gamma=0.5), make_batch()
    assert loss.gamma == 0.5
    out, hand = loss(batch), mm_hand(loss, batch, gamma=0.5)
    torch.testing.assert_close(out["loss_cost_critic"], hand["loss_cost_critic"])
    torch.testing.assert_close(out["loss_disturbance_critic"], hand["loss_disturbance_critic"])


@pytest.mark.parametrize("kind,cls", [(ValueEstimators.TD1, TD1Estimator),
                                      (ValueEstimators.TDLambda, TDLambdaEstimator)])
def test_other_td_estimators_are_accepted(kind, cls):
    loss = mm_loss(estimator=False)
    assert loss.make_value_estimator(kind, gamma=GAMMA) is loss
    assert isinstance(loss._value_estimator, cls)
    # on a batch where every transition ends its own "trajectory" (done everywhere),
    # the multi-step estimators reduce to TD(0): same targets as the hand computation
    batch = make_batch(done_all=True)
    out, hand = loss(batch), mm_hand(loss, batch)
    torch.testing.assert_close(out["loss_cost_critic"], hand["loss_cost_critic"])
    torch.testing.assert_close(out["loss_disturbance_critic"], hand["loss_disturbance_critic"])
    # and a plain batch still runs to finite numbers
    out = loss(make_batch())
    assert all(torch.isfinite(v).all() for v in out.values())


def test_unsupported_estimator_is_refused():
    with pytest.raises(NotImplementedError, match="TD0"):
        mm_loss(estimator=False).make_value_estimator(ValueEstimators.GAE)


# =========================================================================== DDPG
def test_ddpg_outputs_match_hand_computation():
    loss, batch = ddpg_loss(), make_batch()
    out, hand = loss(batch), ddpg_hand(loss, batch)
    assert set(out.keys()) == {"loss_critic", "loss_user", "q_value", "target_value"}
    for key in out.keys():
        torch.testing.assert_close(out[key], hand[key], rtol=1e-5, atol=1e-6, msg=key)
    c = batch["next", "cost"].squeeze(-1)
    torch.testing.assert_close(hand["y"][TERMINATED_ROW], c[TERMINATED_ROW])
    assert (hand["y"][TRUNCATED_ROW] - c[TRUNCATED_ROW]).abs() > 0.1


def test_ddpg_default_estimator_and_gamma():
    loss, batch = ddpg_loss(estimator=False), make_batch()
    out = loss(batch)
    assert isinstance(loss._value_estimator, TD0Estimator)
    torch.testing.assert_close(out["loss_critic"], ddpg_hand(loss, batch, gamma=0.99)["loss_critic"])
    loss.make_value_estimator(ValueEstimators.TD1, gamma=GAMMA)
    assert isinstance(loss._value_estimator, TD1Estimator)
    batch = make_batch(done_all=True)
    torch.testing.assert_close(loss(batch)["loss_critic"], ddpg_hand(loss, batch)["loss_critic"])


def test_ddpg_gradient_routing_and_sign():
    loss, batch = ddpg_loss(), make_batch()
    out, hand = loss(batch), ddpg_hand(loss, batch)
    theta, psi = trainable(loss.user_actor_params), trainable(loss.critic_params)
    assert_grads_equal(out["loss_user"], hand["loss_user"], theta)
    assert_no_grad(out["loss_user"], psi, "loss_user reached the critic")
    assert_grads_equal(out["loss_critic"], hand["loss_critic"], psi)
    assert_no_grad(out["loss_critic"], theta, "loss_critic reached the actor")
    for key in ("q_value", "target_value"):
        assert not out[key].requires_grad
    # one SGD step on loss_user lowers Q(s, π(s)) with the critic fixed
    q_before = hand["loss_user"].item()
    _sgd_step(out["loss_user"], theta, lr=0.05)
    after = ddpg_hand(loss, batch)
    assert after["loss_user"].item() < q_before - 1e-6
    torch.testing.assert_close(after["loss_critic"], hand["loss_critic"])  # critic untouched


# =========================================================================== integration
def _compose(algo: str):
    from hydra import compose, initialize_config_dir

    from mmddpg_rl.config_store import register_configs

    register_configs()
    with initialize_config_dir(config_dir="/work/main/conf", version_base="1.3"):
        return compose("train", overrides=[f"algo={algo}"])


@pytest.fixture(scope="module")
def reacher_envs():
    from mmddpg_rl.envs import make_env

    envs = {"mmddpg": make_env("reacher", seed=0, adversary_force=True),
            "ddpg": make_env("reacher", seed=0, adversary_force=False)}
    yield envs
    for env in envs.values():
        env.close(raise_if_closed=False)


def _build(algo, env):
    from mmddpg_rl.algorithms import get_algorithm

    torch.manual_seed(0)
    return get_algorithm(algo).build(_compose(algo), env)


def _env_batch(env, n=8, seed=0):
    """A replay-like batch with the env's own keys and shapes."""
    gen = torch.Generator().manual_seed(seed)
    spec = env.full_action_spec
    obs = env.observation_spec["observation"].shape[-1]
    td = TensorDict({"observation": torch.randn(n, obs, generator=gen)}, batch_size=[n])
    for key in spec.keys(True, True):
        lo, hi = spec[key].space.low, spec[key].space.high
        td.set(key, lo + (hi - lo) * torch.rand(n, spec[key].shape[-1], generator=gen))
    cost = torch.rand(n, 1, generator=gen)
    term = torch.zeros(n, 1, dtype=torch.bool)
    trunc = torch.zeros(n, 1, dtype=torch.bool)
    term[1], trunc[3] = True, True
    w = td.get(ADVERSARY_ACTION) if ADVERSARY_ACTION in td.keys(True) else torch.zeros(n, 1)
    td["next"] = TensorDict({
        "observation": torch.randn(n, obs, generator=gen), "reward": -cost, "cost": cost,
        "disturbance_cost": w.pow(2).sum(-1, keepdim=True), "terminated": term,
        "truncated": trunc, "done": term | trunc}, batch_size=[n])
    return td


@pytest.mark.parametrize("algo", ["mmddpg", "ddpg"])
def test_one_adam_step_reaches_the_collector_policy(algo, reacher_envs):
    env = reacher_envs[algo]
    parts = _build(algo, env)
    from mmddpg_rl.trainer import make_optimizer

    loss = parts.loss
    optimizer = make_optimizer(parts)
    # the optimiser holds every trainable parameter of the loss once, none of the targets
    held = [p for g in optimizer.param_groups for p in g["params"]]
    assert len(held) == len({id(p) for p in held})
    trainable_ids = {id(p) for p in loss.parameters() if p.requires_grad}
    assert trainable_ids <= {id(p) for p in held}
    targets = [t for n in (MM_NETS if algo == "mmddpg" else DDPG_NETS)
               for t in getattr(loss, f"target_{n}_params").values(True, True)]
    assert not {id(t) for t in targets} & {id(p) for p in held}
    # the collector's policy runs the very modules the loss trains
    assert parts.policy.module[0] is parts.user_actor is loss.user_actor
    if algo == "mmddpg":
        assert parts.policy.module[2] is loss.adversary_actor

    state = env.reset()
    det_before = parts.user_actor(state.clone()).get(USER_ACTION).clone()
    torch.manual_seed(1)
    pol_before = parts.policy(state.clone())
    targets_before = {n: getattr(loss, f"target_{n}_params").clone()
                      for n in (MM_NETS if algo == "mmddpg" else DDPG_NETS)}

    out = loss(_env_batch(env))
    assert isinstance(loss._value_estimator, TD0Estimator)  # default, cfg's γ
    assert loss.gamma == 0.99
    total = sum(out.get(k) for k in parts.active_losses(0))  # what trainer._loop does
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    optimizer.step()

    assert not torch.allclose(parts.user_actor(state.clone()).get(USER_ACTION), det_before,
                              rtol=0, atol=1e-7)
    torch.manual_seed(1)
    pol_after = parts.policy(state.clone())
    keys = [USER_ACTION] + ([ADVERSARY_ACTION] if algo == "mmddpg" else [])
    for key in keys:
        assert not torch.equal(pol_after.get(key), pol_before.get(key)), key
    # the optimiser does not touch target networks
    for name, before in targets_before.items():
        assert (getattr(loss, f"target_{name}_params") == before).all(), name


@pytest.mark.parametrize("algo", ["mmddpg", "ddpg"])
def test_optimizer_groups_hold_only_trainable_parameters(algo, reacher_envs):
    parts = _build(algo, reacher_envs[algo])
    held = [p for params, _ in parts.groups.values() for p in params]
    assert all(isinstance(p, nn.Parameter) and p.requires_grad for p in held)
    assert {id(p) for p in held} == {id(p) for p in parts.loss.parameters() if p.requires_grad}


@pytest.mark.parametrize("algo", ["mmddpg", "ddpg"])
def test_soft_update_moves_every_target_by_tau(algo, reacher_envs):
    parts = _build(algo, reacher_envs[algo])
    loss, tau = parts.loss, 0.005
    names = MM_NETS if algo == "mmddpg" else DDPG_NETS
    updater = SoftUpdate(loss, tau=tau)  # (its init_ hard-syncs targets, as at train start)
    for n in names:
        assert (getattr(loss, f"target_{n}_params") == getattr(loss, f"{n}_params").data).all()
    perturb_targets(loss, names, scale=0.1)
    online = {n: getattr(loss, f"{n}_params").detach().clone() for n in names}
    before = {n: getattr(loss, f"target_{n}_params").clone() for n in names}
    updater.step()
    for n in names:
        after = getattr(loss, f"target_{n}_params")
        for key, old in before[n].items(True, True):
            want = old + tau * (online[n].get(key) - old)
            torch.testing.assert_close(after.get(key), want, rtol=1e-6, atol=1e-7,
                                       msg=f"{n}:{key}")
            if key[-1] in ("weight", "bias"):
                assert not torch.equal(after.get(key), old), f"{n}:{key} did not move"
        # online parameters are untouched
        assert (getattr(loss, f"{n}_params").detach() == online[n]).all(), n


def test_functional_forward_is_the_modules_own_forward_bitwise():
    """The losses run our networks from their parameters (no to_module swap): same bits."""
    from tensordict import TensorDict

    from mmddpg_rl.models import fast_forward, make_actor, make_critic, run_with

    torch.manual_seed(0)
    actor = make_actor(10, -torch.ones(2), 2 * torch.ones(2), out_key=("user", "action"))
    critic = make_critic(["observation", ("user", "action")], 12, out_key="q")
    td = TensorDict({"observation": torch.randn(64, 10), ("user", "action"): torch.randn(64, 2)},
                    batch_size=[64])
    for module, key in ((actor, ("user", "action")), (critic, "q")):
        forward = fast_forward(module)
        assert forward is not None
        params = TensorDict.from_module(module).apply(lambda p: p.detach() * 1.5)
        with params.to_module(module):
            want = module(td.clone()).get(key)
        got = run_with(module, forward, params, td.clone()).get(key)
        assert torch.equal(got, want)
