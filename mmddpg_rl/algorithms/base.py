"""What an algorithm supplies, the registry, and the builders every algorithm shares.

An algorithm is one module of this package: its config dataclass (its own keys, checking
itself), ``build(cfg, env) -> Parts`` and one :func:`register` call. ``Parts`` says
everything the training loop needs: the loss, the exploration policy the collector runs,
the user policy that evaluation runs alone, which parameters each learning rate applies to,
which optimiser group each ``loss_*`` entry trains, and which entries take a step at a given
update. Every list of algorithms in the project (Hydra's store, the study's default, the
report's labels and order, the speed bench's plain-PyTorch reference, tests) is read from :data:`REGISTRY`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Bounded

from ..config import AlgoConfig
from ..envs import ADVERSARY_ACTION, USER_ACTION
from ..exploration import PlayerOUNoise
from ..models import make_actor, make_critic
from ..objectives import CostLoss
from ..errors import bad_value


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
    # update index -> do the targets move by τ after it (default: after every update)
    target_schedule: Callable[[int], bool] | None = None
    # a collected step -> per env, how far the executed action is from the user's own
    # (logged per episode; None: the user's action is what the env executes)
    action_gap: Callable[[TensorDictBase], torch.Tensor] | None = None

    def __post_init__(self):
        declared = set(getattr(self.loss, "out_keys", ()))
        taken = set(self.loss_groups)
        if declared != taken:
            raise ValueError(
                f"{type(self.loss).__name__} returns the losses {sorted(declared)} but the "
                f"optimiser groups take {sorted(taken)}: every loss entry must train a group"
            )
        unknown = set(self.loss_groups.values()) - set(self.groups)
        if unknown:
            raise ValueError(f"loss entries train unknown optimiser groups {sorted(unknown)}")

    def active_losses(self, update: int) -> tuple[str, ...]:
        if self.schedule is None:
            return tuple(self.loss_groups)
        active = self.schedule(update)
        coupled = getattr(self.loss, "coupled", ())
        if coupled and 0 < sum(k in active for k in coupled) < len(coupled):
            raise RuntimeError(f"update {update}: the schedule steps {sorted(active)}, but "
                               f"{type(self.loss).__name__}'s {list(coupled)} are right only "
                               f"stepped together")
        return active

    def targets_move(self, update: int) -> bool:
        return self.target_schedule is None or self.target_schedule(update)


@dataclass(frozen=True)
class Algorithm:
    name: str
    build: Callable[..., Parts]
    config: type[AlgoConfig]  # its Hydra schema, stored as ``<name>_schema``
    uses_force: bool  # does the env carry the adversary's force channel?
    label: str  # how tables and figures name it
    paper: bool = True  # one of the paper's algorithms (the study's default list)
    proposed: bool = False  # the paper's own method (listed first in reports)


# --------------------------------------------------------------------------- registry
REGISTRY: dict[str, Algorithm] = {}


def register(algo: Algorithm) -> Algorithm:
    if algo.name in REGISTRY:
        raise ValueError(f"algorithm {algo.name!r} is registered twice")
    REGISTRY[algo.name] = algo
    return algo


def get_algorithm(name: str) -> Algorithm:

    try:
        return REGISTRY[name]
    except KeyError:
        raise bad_value("algo", name, f"one of {sorted(REGISTRY)}") from None


def paper_algorithms() -> list[str]:
    """The paper's algorithms, in registration order (the study's default)."""
    return [name for name, a in REGISTRY.items() if a.paper]


def report_order() -> tuple[str, ...]:
    """Every algorithm, the paper's own method first, then in registration order."""
    return tuple(sorted(REGISTRY, key=lambda n: not REGISTRY[n].proposed))


# --------------------------------------------------------------------------- helpers
def action_spec(env, key) -> Bounded:
    return env.full_action_spec[key]


def obs_dim(env) -> int:
    return env.observation_spec["observation"].shape[-1]


def user_actor_for(env, algo_cfg) -> TensorDictModule:
    spec = action_spec(env, USER_ACTION)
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


def user_policy(env, algo_cfg, actor: TensorDictModule) -> TensorDictSequential:
    """The user's actor followed by its OU noise (no adversary)."""
    return TensorDictSequential(actor, ou("user", action_spec(env, USER_ACTION), algo_cfg))


def force_players(env, algo_cfg):
    """User and force adversary, and the policy that explores with both (one OU each)."""
    adv_spec = action_spec(env, ADVERSARY_ACTION)
    user = user_actor_for(env, algo_cfg)
    adversary = adversary_actor_for(env, algo_cfg, adv_spec)
    policy = TensorDictSequential(user, ou("user", action_spec(env, USER_ACTION), algo_cfg),
                                  adversary, ou("adversary", adv_spec, algo_cfg))
    return user, adversary, policy, float(adv_spec.space.high.max())


def player_parts(loss, algo_cfg, policy, user, critics: tuple[str, ...], *,
                 adversary: bool = True, schedule=None) -> Parts:
    """Parts whose losses are ``loss_<critic>`` for each critic network (group ``critic``),
    ``loss_user`` (group ``user``) and, with an adversary, ``loss_adversary``."""
    loss_groups = {f"loss_{c}": "critic" for c in critics}
    loss_groups["loss_user"] = "user"
    if adversary:
        loss_groups["loss_adversary"] = "adversary"
    return Parts(loss=loss, policy=policy, user_actor=user,
                 groups=player_groups(loss, algo_cfg, critics, adversary=adversary),
                 loss_groups=loss_groups, schedule=schedule)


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


# --------------------------------------------------------------------------- schedules
def alternating(update: int, *, every: int, always: tuple[str, ...], first: tuple[str, ...],
                second: tuple[str, ...]) -> tuple[str, ...]:
    """``always`` every update; ``first`` for ``every`` updates, then ``second`` for as many."""
    return always + (first if (update // every) % 2 == 0 else second)


def every_nth(update: int, *, n: int, always: tuple[str, ...],
              sometimes: tuple[str, ...]) -> tuple[str, ...]:
    """``always`` every update, ``sometimes`` on updates 0, n, 2n, ..."""
    return always + (sometimes if update % n == 0 else ())
