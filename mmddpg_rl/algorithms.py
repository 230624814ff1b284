"""Name → algorithm registry: how each algorithm builds its networks, loss and policy.

An algorithm is a function ``build(cfg, env) -> Parts``. ``Parts`` says everything the one
shared training loop needs: the loss, the exploration policy the collector runs, the user
policy that evaluation runs alone, which parameters each learning rate applies to, and which
``loss_*`` entries take a gradient step at a given update.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Bounded

from .envs import ADVERSARY_ACTION, USER_ACTION
from .exploration import PlayerOUNoise
from .models import make_actor, make_critic
from .objectives import (
    ActionRobustLoss,
    ActionRobustMixing,
    CostLoss,
    DDPGCostLoss,
    FractionalMinimaxLoss,
    RARLLoss,
)


@dataclass
class Parts:
    loss: CostLoss
    policy: TensorDictModule  # what the collector runs (with exploration)
    user_actor: TensorDictModule  # deterministic user policy, for evaluation
    groups: dict[str, tuple[list[torch.nn.Parameter], float]]  # group -> (params, lr)
    # loss key -> group it trains; the trainer sums the active losses and steps once
    loss_groups: dict[str, str]
    # update index -> loss keys that take a step (default: all of them, every update)
    schedule: Callable[[int], tuple[str, ...]] | None = None
    adversary_bound: float | None = None
    extras: dict = field(default_factory=dict)

    def active_losses(self, update: int) -> tuple[str, ...]:
        return tuple(self.loss_groups) if self.schedule is None else self.schedule(update)


@dataclass(frozen=True)
class Algorithm:
    name: str
    build: Callable[..., Parts]
    uses_force: bool  # does the env carry the adversary's force channel?
    description: str = ""


# --------------------------------------------------------------------------- registry
REGISTRY: dict[str, Algorithm] = {}


def register(algo: Algorithm) -> Algorithm:
    REGISTRY[algo.name] = algo
    return algo




def get_algorithm(name: str) -> Algorithm:
    from .errors import bad_value

    try:
        return REGISTRY[name]
    except KeyError:
        raise bad_value("algo", name, f"one of {sorted(REGISTRY)}") from None


# --------------------------------------------------------------------------- helpers
def _spec(env, key) -> Bounded:
    return env.full_action_spec[key]


def obs_dim(env) -> int:
    return env.observation_spec["observation"].shape[-1]


def user_actor_for(env, algo_cfg) -> TensorDictModule:
    spec = _spec(env, USER_ACTION)
    return make_actor(
        obs_dim(env), spec.space.low, spec.space.high, out_key=USER_ACTION,
        hidden=algo_cfg.actor_hidden, hidden_activation=algo_cfg.actor_activation,
    )


def adversary_actor_for(env, algo_cfg, spec: Bounded) -> TensorDictModule:
    return make_actor(
        obs_dim(env), spec.space.low, spec.space.high, out_key=ADVERSARY_ACTION,
        hidden=algo_cfg.actor_hidden, hidden_activation=algo_cfg.actor_activation,
    )


def critic_for(env, algo_cfg, keys, out_key) -> TensorDictModule:
    spec = env.full_action_spec
    width = obs_dim(env) + sum(spec[k].shape[-1] for k in keys if k != "observation")
    return make_critic(
        ["observation", *keys], width, out_key=out_key,
        hidden=algo_cfg.critic_hidden, hidden_activation=algo_cfg.critic_activation,
    )


def ou(player: str, spec: Bounded, algo_cfg) -> PlayerOUNoise:
    ex = algo_cfg.exploration
    return PlayerOUNoise(player, spec, sigma=ex.sigma, theta=ex.theta, dt=ex.dt)


def force_players(env, algo_cfg):
    """User and force adversary, and the policy that explores with both (one OU each)."""
    adv_spec = _spec(env, ADVERSARY_ACTION)
    user = user_actor_for(env, algo_cfg)
    adversary = adversary_actor_for(env, algo_cfg, adv_spec)
    policy = TensorDictSequential(user, ou("user", _spec(env, USER_ACTION), algo_cfg),
                                  adversary, ou("adversary", adv_spec, algo_cfg))
    return user, adversary, policy, float(adv_spec.space.high.max())


def force_game_parts(loss, algo_cfg, policy, user, bound: float, critics: tuple[str, ...],
                     schedule=None) -> Parts:
    """Parts of a two-critic game against the force adversary (MMDDPG, RARL)."""
    return Parts(
        loss=loss,
        policy=policy,
        user_actor=user,
        groups=player_groups(loss, algo_cfg, critics),
        loss_groups={**{f"loss_{c}": "critic" for c in critics},
                     "loss_user": "user", "loss_adversary": "adversary"},
        schedule=schedule,
        adversary_bound=bound,
    )


def player_groups(loss: CostLoss, algo_cfg, critics: tuple[str, ...], *, adversary: bool = True):
    """The learning-rate groups: critics, user actor, and the adversary actor if any."""
    groups = {"critic": (params_of(loss, *critics), algo_cfg.critic_lr),
              "user": (params_of(loss, "user_actor"), algo_cfg.user_lr)}
    if adversary:
        groups["adversary"] = (params_of(loss, "adversary_actor"), algo_cfg.adversary_lr)
    return groups


def params_of(loss: CostLoss, *names: str) -> list[torch.nn.Parameter]:
    # trainable leaves only: the actors' ScaledTanh buffers live in the same tensordict
    return [p for n in names for p in getattr(loss, f"{n}_params").values(True, True)
            if p.requires_grad]


# --------------------------------------------------------------------------- algorithms
def build_ddpg(cfg, env) -> Parts:
    a = cfg.algo
    actor = user_actor_for(env, a)
    critic = critic_for(env, a, [USER_ACTION], "state_action_value")
    loss = DDPGCostLoss(actor, critic, gamma=a.gamma)
    return Parts(
        loss=loss,
        policy=TensorDictSequential(actor, ou("user", _spec(env, USER_ACTION), a)),
        user_actor=actor,
        groups=player_groups(loss, a, ("critic",), adversary=False),
        loss_groups={"loss_critic": "critic", "loss_user": "user"},
    )


def build_mmddpg(cfg, env) -> Parts:
    a = cfg.algo
    user, adversary, policy, bound = force_players(env, a)
    q1 = critic_for(env, a, [USER_ACTION, ADVERSARY_ACTION], "cost_value")
    q2 = critic_for(env, a, [ADVERSARY_ACTION], "disturbance_value")
    loss = FractionalMinimaxLoss(user, adversary, q1, q2, eps=a.eps, floor=a.floor,
                                 gamma=a.gamma,
                                 adversary_bound=bound)
    return force_game_parts(loss, a, policy, user, bound, ("cost_critic", "disturbance_critic"))


def _alternating(update: int, *, every: int, always: tuple[str, ...], first: tuple[str, ...],
                 second: tuple[str, ...]) -> tuple[str, ...]:
    """``always`` every update; ``first`` for ``every`` updates, then ``second`` for as many."""
    return always + (first if (update // every) % 2 == 0 else second)


def _every_nth(update: int, *, n: int, always: tuple[str, ...],
               sometimes: tuple[str, ...]) -> tuple[str, ...]:
    """``always`` every update, ``sometimes`` on updates 0, n, 2n, ..."""
    return always + (sometimes if update % n == 0 else ())


def build_rarl(cfg, env) -> Parts:
    """RARL, DDPG form (SPEC §3): Q1(s,a) for the user, Q2(s,w) for the force adversary."""
    a = cfg.algo
    user, adversary, policy, bound = force_players(env, a)
    q1 = critic_for(env, a, [USER_ACTION], "user_value")
    q2 = critic_for(env, a, [ADVERSARY_ACTION], "adversary_value")
    loss = RARLLoss(user, adversary, q1, q2, gamma=a.gamma, adversary_bound=bound)
    schedule = None  # alternate_every = 0: every loss every update (paper Algorithm 2)
    if a.alternate_every:
        schedule = partial(_alternating, every=int(a.alternate_every),
                           always=("loss_user_critic", "loss_adversary_critic"),
                           first=("loss_user",), second=("loss_adversary",))
    return force_game_parts(loss, a, policy, user, bound, ("user_critic", "adversary_critic"),
                            schedule)


def _build_action_robust(cfg, env, mode: str) -> Parts:
    """PR-/NR-DDPG (SPEC §3): the adversary acts in the user's action space, no force."""
    a = cfg.algo
    if ADVERSARY_ACTION in env.full_action_spec.keys(True, True):
        raise ValueError(
            f"{a.name} needs an env without a force channel (make_env(..., "
            f"adversary_force=False)): its adversary acts through the user's action"
        )
    user_spec = _spec(env, USER_ACTION)
    user = user_actor_for(env, a)
    adversary = adversary_actor_for(env, a, user_spec)  # same dim and bounds as the user
    critic = critic_for(env, a, [USER_ACTION], "state_action_value")  # Q(s, executed action)
    bound = float(user_spec.space.high.max())
    loss = ActionRobustLoss(user, adversary, critic, mode=mode, alpha=a.alpha, gamma=a.gamma,
                            adversary_bound=bound)
    # user + OU noise -> adversary (no noise) -> executed action at ("user", "action")
    policy = TensorDictSequential(
        user, ou("user", user_spec, a), adversary, ActionRobustMixing(mode, a.alpha)
    )
    n = int(a.user_steps_per_adversary_step)
    schedule = None  # n = 1: every loss every update
    if n > 1:
        schedule = partial(_every_nth, n=n, always=("loss_critic", "loss_user"),
                           sometimes=("loss_adversary",))
    return Parts(
        loss=loss,
        policy=policy,
        user_actor=user,
        groups=player_groups(loss, a, ("critic",)),
        loss_groups={"loss_critic": "critic", "loss_user": "user",
                     "loss_adversary": "adversary"},
        schedule=schedule,
        adversary_bound=bound,
    )


def build_pr_ddpg(cfg, env) -> Parts:
    return _build_action_robust(cfg, env, "pr")


def build_nr_ddpg(cfg, env) -> Parts:
    return _build_action_robust(cfg, env, "nr")


# --------------------------------------------------------------------------- registrations
register(Algorithm("ddpg", build_ddpg, uses_force=False, description="DDPG on cost, no adversary"))
register(Algorithm("mmddpg", build_mmddpg, uses_force=True,
                   description="fractional minimax DDPG with a force adversary"))
register(Algorithm("rarl", build_rarl, uses_force=True,
                   description="RARL (DDPG form): two critics on the cost, force adversary"))
register(Algorithm("pr_ddpg", build_pr_ddpg, uses_force=False,
                   description="PR-MDP DDPG: the adversary takes over the action w.p. alpha"))
register(Algorithm("nr_ddpg", build_nr_ddpg, uses_force=False,
                   description="NR-MDP DDPG: executed action (1-alpha)·user + alpha·adversary"))
