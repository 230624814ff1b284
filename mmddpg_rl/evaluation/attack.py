"""Worst-case evaluation: a force attacker trained against each frozen user policy.

The paper's protocols hold one random force per episode; its claim is robustness against an
*adversary*. ``attack`` measures that the way adversarial-policy work does (Gleave et al.
2020; the learned attacks of Zhang et al. 2021): it trains a DDPG attacker μ(s) that pushes
the task's disturbed body with a force in the box ``[-bound, bound]^d`` to maximise the
user's discounted cost while the user policy stays frozen and deterministic, then plays the
user against μ's deterministic, state-dependent force.

The attacker is the adversary half of RARL (SPEC §3) with the user fixed, trained by the
project's own machinery: its loss is ``objectives.ForceAdversaryLoss`` (RARL's
``AdversaryTerms`` alone: a critic ``Q(s, w)`` on the user's cost,
``y = c + γ·(1 − terminated)·Q'(s', μ'(s'))``, ½·MSE; the actor ascends ``Q(s, μ(s))``
through the frozen critic; a time limit keeps bootstrapping, as in training), its instances
are stacked and vmapped as a seed batch's seeds are (``seed_batch.stack_parts``,
``SeedBatchLoss``), and each update is the trainer's (``update.update``: fused Adam, fused
soft targets). OU exploration in units of the bound. Rates, τ, γ, activations and the OU
settings are the paper's (``AlgoConfig``, Table II): critic 1e-3, attacker 1e-4 (the paper's
adversary rate), τ = 0.005, γ = 0.99. The networks are [128, 128]
(``AttackSettings.hidden``), not the paper's [256, 256]: within a few points of its rise
wherever an attack hurts, at a third of the update's cost (docs/attack.md, "Width"). Until
commit cf99024 the attacker had a DDPG trainer of its own; this one trains bit for bit as it
did (``tests/test_bitwise.py``), so the published attacks stand.

Every (policy, attacker seed) pair is one *instance*; all instances train together in one
process: their networks are stacked (``TensorDict.from_modules``) and run under
``torch.vmap``, one batched MuJoCo engine steps every instance's episode, and one replay
buffer holds every instance's transitions side by side (a minibatch draws the same time
indices for every instance, as the published attacks did, where a seed batch's
``PerSeedSampler`` draws each seed's own; the instances' data differ, so their updates are
still their own). Nothing of a user policy is trained or changed: its parameters are copied,
detached,
into the stack and read only. A task without a batched kernel (``physics.has_kernel``:
several pushed bodies, early termination, another model) is stepped by
``physics.GymnasiumBatch``, one Gymnasium instance per simulation (slower, the same
protocol); there an instance whose episode terminates restarts at the next step, and an
evaluation episode that terminates scores its discounted cost up to the step it ended.

Evaluation: ``episodes`` episodes per instance with the reset seeds of the robustness
protocols' scheme (``sampling.episode_draws(seed, episodes)``), played three ways on the
same seeds: nominal (no force), uniform random forces (each step a fresh draw from the
box, from episode ``e``'s own generator, the same for every policy), and the trained
attacker (deterministic). The costs are the protocols' discounted episode costs (γ = 0.99).

The worst case (:mod:`.attack_family`): on the same episodes the task's family of simple
state-feedback attackers is played too (one condition per member, ``attack_family`` in the
task's definition), and the ``worst`` condition holds, per policy, the episodes of the
strongest attacker among the trained attacker's seeds and the family (``worst_of`` names
it). ``add_family`` plays the family for a result that lacks it (a published attack).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Sequence
import copy
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.data import Bounded, TensorDictReplayBuffer

from ..algorithms import Parts
from ..algorithms.base import params_of
from ..config import AlgoConfig
from ..envs import ADVERSARY_ACTION, ForceSite, make_gym_env
from .grids import as_task
from ..errors import bad_value
from ..exploration import PlayerOUNoise
from ..files import atomic_path
from ..models import functional_forward, linear_weight_keys, make_actor, make_critic
from ..objectives import ForceAdversaryLoss
from ..seed_batch import SeedBatchLoss, network_view, seed_stack, stack_parts
from ..storage import RowStorage
from ..update import learning, update
from .grids import GAMMA
from .physics import has_kernel, make_physics
from .rollout import discounted_cost
from .sampling import check_seed, episode_draws, episode_rng
from .attack_family import FamilyForces, family_conditions, with_worst

#: The conditions every attack result has; the task's family members (``TaskSpec.family``)
#: and ``worst`` come after them.
CONDITIONS = ("nominal", "random", "attacker")
#: The tables the attack protocol writes per evaluated policy (``<stem>.csv``, read back by
#: the report and the bundle): per bound and condition, per episode, the attackers' training.
OUTPUT_TABLES = ("attack", "attack_episodes", "attack_training")

#: Default bounds per task, newtons per force axis, in increasing order (docs/attack.md): the
#: training bound (SPEC §2), one matching the largest force of the Gaussian grid (Reacher:
#: the largest mean magnitude, 5 N; Pusher: the largest per-axis std, 2 N), and the measured
#: one, the smallest bound of the scan at which the trained attacker raised the published
#: DDPG seed-0 policy's cost by 20 % (results/attack_scan: Reacher 200 N, Pusher 1 N, with the
#: default [128, 128] attacker; the paper-width one reached 20 % at 100 N).
def default_bounds(env) -> tuple[float, ...]:
    """The attack bounds of the task's definition (``attack_bounds`` in
    ``conf/env/<task>.yaml``; 1, 2 and 4 times its training bound where it names none)."""
    return as_task(env).default_attack_bounds


def attack_table(results: Sequence["AttackResult"]) -> pd.DataFrame:
    """One row per (bound, policy, condition) of several attacks of the same policies, with
    ``rise``: the condition's mean cost over the policy's nominal mean cost, minus one.
    Where the nominal cost is negative (a task whose rewards are positive: cost = −reward)
    it is the change over ``|nominal|``, so that a rise still means more cost."""
    table = pd.concat([r.summary() for r in results], ignore_index=True)
    nominal = table[table.condition == "nominal"].set_index(["bound", "policy"])["mean"]
    table["rise"] = [_rise(row["mean"], nominal[(row.bound, row.policy)])
                     for _, row in table.iterrows()]
    return table


def _rise(mean: float, nominal: float) -> float:
    if nominal > 0:
        return mean / nominal - 1  # the published tables' own arithmetic
    return (mean - nominal) / abs(nominal)


@dataclass(frozen=True)
class AttackSettings:
    """The attacker's budget and the evaluation's size (defaults: docs/attack.md).

    ``steps`` env steps per instance, the first ``learning_starts`` with uniform random
    forces and no updates (the "random phase"), then one update per step on minibatches of
    ``batch_size``.
    """

    steps: int = 20_000
    learning_starts: int = 5_000
    batch_size: int = 128
    # the attacker's actor and critic hidden sizes: narrower than the paper's [256, 256] for
    # speed, measured nearly as strong where an attack hurts (docs/attack.md, "Width").
    # The only width read: ``algo``'s actor_hidden / critic_hidden are refused if changed
    hidden: tuple[int, ...] = (128, 128)
    attacker_seeds: tuple[int, ...] = (0, 1)
    episodes: int = 100
    seed: int = 0  # the evaluation episodes' seed (the protocols' scheme)
    algo: AlgoConfig = field(default_factory=lambda: AlgoConfig(name="attack"))

    def check(self) -> None:
        for key in ("steps", "batch_size", "episodes"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise bad_value(f"attack.{key}", value, "an integer >= 1")
        if (isinstance(self.learning_starts, bool) or not isinstance(self.learning_starts, int)
                or not 0 <= self.learning_starts < self.steps):
            raise bad_value("attack.learning_starts", self.learning_starts,
                            f"an integer in [0, steps={self.steps})")
        default = AlgoConfig(name="attack")
        for key in ("actor_hidden", "critic_hidden"):  # not read: a silent no-op otherwise
            if list(getattr(self.algo, key)) != list(getattr(default, key)):
                raise bad_value(f"attack.algo.{key}", list(getattr(self.algo, key)),
                                f"its default {list(getattr(default, key))}: the attacker's "
                                "width is attack.hidden")
        hidden = list(self.hidden)
        if not hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1
                             for h in hidden):
            raise bad_value("attack.hidden", hidden, "a non-empty list of integers >= 1")
        seeds = list(self.attacker_seeds)
        if not seeds or len(set(seeds)) != len(seeds):
            raise bad_value("attack.attacker_seeds", seeds, "a non-empty list of distinct seeds")
        for s in seeds:
            check_seed(s)
        check_seed(self.seed)


@dataclass
class AttackResult:
    """``episodes``: one row per (policy, condition, attacker_seed, episode) with its
    discounted ``cost`` (nominal and random rows have ``attacker_seed = -1``: they do not
    depend on the attacker); ``summary()``: per policy and condition, the mean over
    episodes (and attacker seeds), the std over episodes, the std over attacker seeds."""

    env: str
    bound: float
    episodes: pd.DataFrame
    train_curve: pd.DataFrame  # per instance: mean training-episode discounted cost by step
    # the trained attackers (instance i: policy i // S, attacker seed i % S), for a caller
    # that plays them again (a video); never saved
    attacker: Any = field(default=None, repr=False, compare=False)

    def save(self, path: Path) -> None:
        """Into the directory ``path`` (two parquet files and the bound; written to a
        sibling and renamed, so a kill leaves either the whole result or none of it)."""
        # keep_theirs: another process may save this same result first (the same numbers)
        with atomic_path(path, keep_theirs=True) as tmp:
            tmp.mkdir(parents=True)
            self.episodes.to_parquet(tmp / "episodes.parquet", index=False)
            self.train_curve.to_parquet(tmp / "train_curve.parquet", index=False)
            (tmp / "result.json").write_text(json.dumps({"env": self.env, "bound": self.bound}))

    @classmethod
    def load(cls, path: Path) -> "AttackResult":
        path = Path(path)
        head = json.loads((path / "result.json").read_text())
        return cls(head["env"], float(head["bound"]), pd.read_parquet(path / "episodes.parquet"),
                   pd.read_parquet(path / "train_curve.parquet"))

    def summary(self) -> pd.DataFrame:
        rows = []
        e = self.episodes
        if "worst_of" not in e:
            e = e.assign(worst_of=e["condition"])
        for (policy, condition), g in e.groupby(["policy", "condition"], sort=False):
            per_seed = g.groupby("attacker_seed")["cost"]
            rows.append({"policy": policy, "condition": condition, "bound": self.bound,
                         "mean": g["cost"].mean(),
                         "std_episodes": per_seed.std(ddof=1).mean(),
                         "std_attacker_seeds": (per_seed.mean().std(ddof=1)
                                                if per_seed.ngroups > 1 else 0.0),
                         "worst_of": str(g["worst_of"].iloc[0])})
        return pd.DataFrame(rows)


# --------------------------------------------------------------------------- stacked nets
class _Stack:
    """``n`` networks of one architecture as one stacked parameter set, run under vmap.

    Laid out as the training's seed batch lays its seeds out (:mod:`mmddpg_rl.seed_batch`):
    every linear weight stored as the contiguous stack of ``W^T``, so each layer is one
    ``bmm`` on contiguous memory forwards and backwards, and run through the networks' own
    operations (:func:`mmddpg_rl.models.functional_forward`) rather than by swapping the
    parameters into a module at every call.
    """

    def __init__(self, modules: Sequence[torch.nn.Module]):
        """The frozen stack of ``modules``: their parameters copied, detached, read only."""
        self._bind(modules[0])
        sets = [TensorDict.from_module(m, as_module=False) for m in modules]
        stacked = sets[0].named_apply(
            lambda key, *leaves: seed_stack([v.detach() for v in leaves],
                                            transposed=key in self._transposed),
            *sets[1:], nested_keys=True, batch_size=[len(modules)], filter_empty=False)
        self.params = stacked.lock_()

    @classmethod
    def over(cls, base: torch.nn.Module, params: TensorDictBase) -> "_Stack":
        """A stack that runs ``params`` (already stacked in this layout, e.g. a seed-batch
        loss's live parameters of ``base``'s architecture) without copying them."""
        out = cls.__new__(cls)
        out._bind(base)
        out.params = params
        return out

    def _bind(self, base: torch.nn.Module) -> None:
        self.base, self._forward = base, functional_forward(base)
        self._transposed = (frozenset(linear_weight_keys(base)) if self._forward is not None
                            else frozenset())

    def __call__(self, params, *inputs: torch.Tensor) -> torch.Tensor:
        """``inputs`` ``[n, B, ...]`` -> ``[n, B, out]`` with the stacked ``params`` (this
        stack's own, its ``.data`` or a clone of it: a target)."""
        view = network_view(params, self._transposed)
        if self._forward is not None:
            return torch.vmap(self._forward, randomness="error")(view, *inputs)

        def one(p, *x):  # a network functional_forward does not know
            with p.to_module(self.base):
                return self.base(*x)
        return torch.vmap(one, randomness="error")(view, *inputs)


def _actor_net(module) -> torch.nn.Module:
    return module.module if hasattr(module, "module") else module


def _instance_init(make: Callable[[], torch.nn.Module], seeds: Sequence[int]):
    """One freshly initialised network per seed, each from its own torch generator state."""
    out = []
    for s in seeds:
        torch.manual_seed(s)
        out.append(make())
    return out


# --------------------------------------------------------------------------- checks
def _check_users(users, env: str, obs_dim: int, act_dim: int) -> list[torch.nn.Module]:
    users = list(users) if isinstance(users, (list, tuple)) else [users]
    if not users:
        raise bad_value("users", [], "one or more user actors")
    nets = []
    probe = torch.zeros(1, obs_dim)
    for i, u in enumerate(users):
        if not isinstance(u, torch.nn.Module):
            raise bad_value(f"users[{i}]", f"<{type(u).__name__}>",
                            "a user actor (a TensorDict module from a checkpoint or bundle)")
        net = _actor_net(u)
        try:
            with torch.no_grad():
                out = net(probe)
        except Exception as err:  # wrong input width: not this env's policy
            raise bad_value(f"users[{i}]", f"<{type(u).__name__}>",
                            f"a user actor of {env} (observation width {obs_dim}): {err}") from None
        if out.shape[-1] != act_dim:
            raise bad_value(f"users[{i}]", f"<{type(u).__name__}>",
                            f"a user actor of {env} with {act_dim} actions, not {out.shape[-1]}")
        nets.append(net)
    shapes = {tuple((k, tuple(v.shape)) for k, v in n.state_dict().items()) for n in nets}
    if len(shapes) > 1:
        raise bad_value("users", f"{len(nets)} actors", "actors of one architecture")
    return nets


def check_bound(bound) -> float:
    if (isinstance(bound, bool) or not isinstance(bound, (int, float))
            or not math.isfinite(bound) or bound <= 0):
        raise bad_value("bound", bound, "a finite number of newtons > 0 (per force axis)")
    return float(bound)


def attack_key(env: str, users, bound: float, settings: "AttackSettings",
               body: str | None = None) -> str:
    """What one ``attack`` call's result depends on, as a hex digest: the task, the bound,
    the settings and every user's parameters bit for bit (``attack`` is deterministic in
    them, so a result saved under this key is the one a rerun would compute)."""
    h = hashlib.sha256(json.dumps({"env": env, "body": body, "bound": float(bound),
                                   "settings": asdict(settings)}, sort_keys=True,
                                  default=str).encode())
    for u in (users if isinstance(users, (list, tuple)) else [users]):
        for k, v in _actor_net(u).state_dict().items():
            h.update(k.encode())
            h.update(v.detach().contiguous().cpu().numpy().tobytes())
    return h.hexdigest()


# --------------------------------------------------------------------------- attack
def attack(env: str, users, *, bound: float, settings: AttackSettings | None = None,
           body: str | None = None, progress: Callable[[int, float], None] | None = None,
           physics_threads: int | None = 1) -> AttackResult:
    """Train an attacker against each of ``users`` (one or several user actors of ``env``)
    within ``bound`` newtons per axis, and evaluate them (module docstring).

    ``settings``: budget, attacker seeds, episodes (``AttackSettings``). ``body``: the body
    the attacker pushes (default: the task's disturbed body, SPEC §2). ``progress(step,
    mean_train_cost)`` is called every 1,000 steps. Same arguments, same numbers.
    """
    task = as_task(env)
    if body is not None:  # checked against the MuJoCo model just below
        task = replace(task, forces=(ForceSite(body, task.forces[0].axes),))
    bound = check_bound(bound)
    s = settings or AttackSettings()
    s.check()
    probe = make_gym_env(task)  # also checks the body against the MuJoCo model
    obs_dim, act_dim = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    user_nets = _check_users(users, env, obs_dim, act_dim)
    with torch.random.fork_rng(devices=[]):  # the caller's torch RNG is left as it was
        return _attack(task, user_nets, obs_dim, bound, s, progress, physics_threads)


def _attack(task, user_nets, obs_dim: int, bound: float, s: AttackSettings, progress,
            physics_threads) -> AttackResult:
    P, S = len(user_nets), len(s.attacker_seeds)
    n = P * S  # instance i: policy i // S against attacker seed s.attacker_seeds[i % S]
    users_stack = _Stack([user_nets[i // S] for i in range(n)])
    learner = _Attackers(obs_dim, task.force_dim, bound, n, s)
    rng = np.random.default_rng([*s.attacker_seeds, P])  # training resets, random phase
    torch.manual_seed(int(rng.integers(2**31)))  # the OU draws and the buffer's sampling
    curve = _train(task, users_stack, learner, rng, s, progress, physics_threads)
    train_curve = pd.DataFrame([
        {"instance": i, "policy": i // S, "attacker_seed": s.attacker_seeds[i % S],
         "episode": k, "step": at, "cost": c}
        for i, k, at, c in curve])
    episodes = _evaluate(task, user_nets, users_stack, learner.actor, bound, s,
                         physics_threads)
    return AttackResult(task.name, bound, episodes, train_curve, attacker=learner.actor)


class _Attackers:
    """Every instance's attacker: RARL's adversary half (``ForceAdversaryLoss``: a critic
    ``Q(s, w)`` on the user's cost and the actor μ(s) that ascends it), one per instance,
    each initialised from its own seed, stacked as the training's seeds are
    (``seed_batch.stack_parts``: one loss under ``torch.vmap``), and stepped by the trainer's
    own update (``update.update``: critic, then actor against the updated critic, fused Adam,
    fused soft update); the OU noise in units of the bound; and the replay buffer that holds
    every instance's transitions side by side."""

    def __init__(self, obs_dim: int, d: int, bound: float, n: int, s: AttackSettings):
        a = self.algo = s.algo
        S = len(s.attacker_seeds)
        self.n, self.d, self.bound, self.learning_starts = n, d, bound, s.learning_starts
        low, high = -bound * torch.ones(d), bound * torch.ones(d)
        seeds = [s.attacker_seeds[i % S] * 100_003 + i // S for i in range(n)]
        actors = _instance_init(lambda: make_actor(
            obs_dim, low, high, out_key=ADVERSARY_ACTION, hidden=s.hidden,
            hidden_activation=a.actor_activation), seeds)
        critics = _instance_init(lambda: make_critic(
            ["observation", ADVERSARY_ACTION], obs_dim + d, out_key="attack_value",
            hidden=s.hidden, hidden_activation=a.critic_activation), [x + 7 for x in seeds])
        members = [_parts(actor, critic, a, bound) for actor, critic in zip(actors, critics)]
        template = _parts(copy.deepcopy(actors[0]), copy.deepcopy(critics[0]), a, bound)
        parts = stack_parts(template, members)
        _, self.optimizer, self.updater = learning(parts, a)
        self.parts = replace(parts, loss=SeedBatchLoss(parts.loss))
        self.updates = 0
        # the actors as the collection and the evaluation run them: the loss's own stacked
        # parameters, so every update is seen there
        self.actor = _Stack.over(actors[0].module, parts.loss.adversary_actor_params.get("module"))
        ex = a.exploration
        self.noise = PlayerOUNoise("adversary", Bounded(low.expand(n, d), high.expand(n, d),
                                                        (n, d)),
                                   sigma=ex.sigma, theta=ex.theta, dt=ex.dt)
        self.buffer = TensorDictReplayBuffer(storage=RowStorage(s.steps),
                                             batch_size=s.batch_size)
        self._ou: dict = {}

    def forces(self, step: int, obs: torch.Tensor, fresh: np.ndarray,
               rng: np.random.Generator) -> torch.Tensor:
        """The forces ``[n, d]`` of this step: uniform in the random phase, then the actors'
        with OU noise (its state travels from step to step, as in a collector)."""
        n, d, bound = self.n, self.d, self.bound
        if step < self.learning_starts:
            return torch.from_numpy(rng.uniform(-bound, bound, size=(n, d)).astype(np.float32))
        with torch.no_grad():
            mu = self.actor(self.actor.params, obs.unsqueeze(1)).squeeze(1)
        td = TensorDict({"observation": obs, ADVERSARY_ACTION: mu, **self._ou,
                         "is_init": torch.from_numpy(fresh.copy()).unsqueeze(-1)},
                        batch_size=[n])
        td = self.noise(td)
        self._ou = {k: td.get(k) for k in self.noise.state_keys}
        return td.get(ADVERSARY_ACTION)

    def update(self) -> None:
        # one minibatch of time indices for every instance (the published attacks' sampling)
        batch = self.buffer.sample().transpose(0, 1)
        update(self.parts, self.optimizer, self.updater, batch, self.updates, seeds=self.n)
        self.updates += 1


def _parts(actor, critic, a: AlgoConfig, bound: float) -> Parts:
    """One attacker's loss and optimiser groups (critic: the critic's rate; the attacker: the
    paper's adversary rate)."""
    loss = ForceAdversaryLoss(actor, critic, gamma=a.gamma, adversary_bound=bound)
    return Parts(loss=loss, policy=TensorDictSequential(actor), user_actor=None,
                 groups={"critic": (params_of(loss, "adversary_critic"), a.critic_lr),
                         "adversary": (params_of(loss, "adversary_actor"), a.adversary_lr)},
                 loss_groups={"loss_adversary_critic": "critic", "loss_adversary": "adversary"})


def transition(obs, force, cost, next_obs, terminated) -> TensorDict:
    """One step of every instance as the loss reads it (``[n]``): the bootstrap stops at
    termination and never at the time limit (``done`` is ``terminated``; the losses' TD(0)
    target reads ``terminated`` only)."""
    n = obs.shape[0]
    term = torch.from_numpy(terminated).reshape(n, 1)
    return TensorDict({"observation": obs, ADVERSARY_ACTION: force,
                       "next": {"observation": next_obs, "cost": cost.reshape(n, 1),
                                "terminated": term, "done": term.clone()}}, batch_size=[n])


class _Episodes:
    """Each instance's training episode: its costs so far, its length, its number. An
    episode ends at the time limit or, on a task that terminates, when it terminates, and
    its instance restarts at the next step. On the kernel tasks nothing terminates, so every
    episode ends at T together and all restart on one draw (the published attacks)."""

    def __init__(self, n: int, T: int, gamma: float):
        self.n, self.T, self.gamma = n, T, gamma
        self.costs = np.zeros((n, T))
        self.elapsed, self.number = np.zeros(n, np.int64), np.zeros(n, np.int64)
        self.done, self.last = np.ones(n, bool), np.full(n, np.nan)
        self.curve: list[tuple[int, int, int, float]] = []  # (instance, episode, step, cost)

    def start(self, physics, rng: np.random.Generator, obs: np.ndarray | None):
        """Restart the ended episodes; ``(observations, which restarted)``."""
        n, fresh = self.n, self.done
        if fresh.all():
            obs = physics.reset(rng.integers(0, 2**31, size=n), None, np.ones(n), np.ones(n))
        elif fresh.any():
            which = np.flatnonzero(fresh)
            obs = physics.reset_some(which, rng.integers(0, 2**31, size=len(which)))
        self.elapsed[fresh] = 0
        self.costs[fresh] = 0.0
        return obs, fresh

    def record(self, step: int, cost: np.ndarray, terminated: np.ndarray) -> None:
        self.costs[np.arange(self.n), self.elapsed] = cost
        self.elapsed += 1
        done = self.done = terminated | (self.elapsed >= self.T)
        if done.all():
            ended = discounted_cost(self.costs, self.gamma)
            self.curve += [(i, int(self.number[i]), step + 1, ended[i]) for i in range(self.n)]
            self.last[:] = ended
        elif done.any():
            for i in np.flatnonzero(done):
                c = float(discounted_cost(self.costs[i:i + 1], self.gamma)[0])
                self.curve.append((int(i), int(self.number[i]), step + 1, c))
                self.last[i] = c
        self.number[done] += 1


def _train(task, users_stack: _Stack, learner: _Attackers, rng: np.random.Generator,
           s: AttackSettings, progress, physics_threads) -> list[tuple]:
    """Train every instance's attacker for ``s.steps`` env steps; the finished training
    episodes ``(instance, episode, step, discounted cost)``."""
    n = learner.n
    physics = make_physics(task, n, nthread=physics_threads)
    episodes = _Episodes(n, task.max_episode_steps, s.algo.gamma)
    obs = None
    for step in range(s.steps):
        obs, fresh = episodes.start(physics, rng, obs)
        o = torch.from_numpy(obs.astype(np.float32))
        w = learner.forces(step, o, fresh, rng)
        physics.set_forces(w.numpy().astype(np.float64))
        with torch.no_grad():
            u = users_stack(users_stack.params, o.unsqueeze(1)).squeeze(1).numpy()
        next_obs, cost = physics.step(u)
        terminated = physics.terminated[:n].copy()
        row = transition(o, w, torch.from_numpy(cost.astype(np.float32)),
                         torch.from_numpy(next_obs.astype(np.float32)), terminated)
        learner.buffer.extend(row.unsqueeze(0))
        obs = next_obs
        episodes.record(step, cost, terminated)
        if step >= s.learning_starts:
            learner.update()
        if progress is not None and (step + 1) % 1000 == 0 and episodes.curve:
            progress(step + 1, float(np.nanmean(episodes.last)))
    return episodes.curve


#: Most simulations one evaluation engine steps at once (the rows of one chunk of episodes);
#: on a task without a kernel, one Gymnasium instance each, so fewer.
EVAL_ROWS = 1024
GYM_ROWS = 64


def _evaluate(task, user_nets, users_stack: _Stack, actor: _Stack, bound: float,
              s: AttackSettings, physics_threads: int | None) -> pd.DataFrame:
    """The three conditions on the same reset seeds: nominal and random once per policy
    (they do not depend on the attacker), the attacker once per instance (``users_stack``
    and ``actor``: instance i is policy i // S against attacker seed i % S)."""
    S = len(s.attacker_seeds)
    n = len(user_nets) * S
    reset_seeds, _, _ = episode_draws(s.seed, s.episodes)
    T, d = task.max_episode_steps, task.force_dim
    # per-step random forces of episode e: from its own generator, the same for every policy
    random_forces = np.stack([episode_rng(s.seed, e).uniform(-bound, bound, (T, d))
                              for e in range(s.episodes)])  # [episodes, T, d]
    policies = _Stack(user_nets)
    P = len(user_nets)
    rows = []
    for condition, users, k in (("nominal", policies, P), ("random", policies, P),
                                ("attacker", users_stack, n)):
        def force(o, eps, t, physics, condition=condition, k=k):
            if condition == "attacker":
                return actor(actor.params, o).reshape(-1, d).numpy().astype(np.float64)
            if condition == "random":
                return np.tile(random_forces[eps, t], (k, 1))
            return np.zeros((k * len(eps), d))
        disc = _play(task, users, k, force, reset_seeds, physics_threads)
        for i in range(k):
            rows += [{"policy": i if k == P else i // S,
                      "attacker_seed": s.attacker_seeds[i % S] if k == n else -1,
                      "condition": condition, "episode": e, "reset_seed": int(reset_seeds[e]),
                      "cost": disc[i, e]} for e in range(s.episodes)]
    episodes = pd.concat([pd.DataFrame(rows),
                          _family_episodes(task, policies, bound, reset_seeds, physics_threads)],
                         ignore_index=True)
    return with_worst(episodes, family_conditions(task))


def _family_episodes(task, policies: _Stack, bound: float, reset_seeds: np.ndarray,
                     physics_threads: int | None) -> pd.DataFrame:
    """Each family member's condition (``attack_family``), every policy of the stack ``policies``
    on the protocol's episodes, in the protocol's blocks of episodes."""
    P = policies.params.batch_size[0]
    rows = []
    for member in task.family:
        family: list[FamilyForces] = []

        def force(o, eps, t, physics, member=member):
            if not family or family[0].physics is not physics:
                family[:] = [FamilyForces(task, physics)]
            return family[0].forces(member, bound, t)
        disc = _play(task, policies, P, force, reset_seeds, physics_threads)
        for i in range(P):
            rows += [{"policy": i, "attacker_seed": -1, "condition": member.name,
                      "episode": e, "reset_seed": int(reset_seeds[e]), "cost": disc[i, e]}
                     for e in range(len(reset_seeds))]
    return pd.DataFrame(rows, columns=["policy", "attacker_seed", "condition", "episode",
                                       "reset_seed", "cost"])


def add_family(result: AttackResult, users, *, episodes: int | None = None, seed: int = 0,
               physics_threads: int | None = 1) -> AttackResult:
    """``result`` (an attack of ``users``, in the order it attacked them; its ``nominal``,
    ``random`` and ``attacker`` rows) with the task's family played on the same episodes
    (``episodes`` per policy, the protocol's reset seeds of ``seed``) and the ``worst``
    condition: evaluation only, no attacker is trained. A family or worst case already in
    ``result`` is replaced. The nominal rows are played again and must equal the result's
    (the same episodes, the same policies): a mismatch is an error, not a silent merge."""
    task = as_task(result.env)
    e = result.episodes
    base = e[e.condition.isin(CONDITIONS)].drop(columns="worst_of", errors="ignore")
    n_eps = int(base["episode"].nunique()) if episodes is None else int(episodes)
    reset_seeds, _, _ = episode_draws(seed, n_eps)
    probe = make_gym_env(task)
    obs_dim, act_dim = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    nets = _check_users(users, task.name, obs_dim, act_dim)
    policies = _Stack(nets)
    P = len(nets)
    got = base[base.condition == "nominal"].sort_values(["policy", "episode"])
    if not np.array_equal(got["reset_seed"].to_numpy(),
                          np.tile(reset_seeds, P).astype(got["reset_seed"].dtype)):
        raise bad_value("result", f"<attack of {task.name} at {result.bound:g} N>",
                        f"an attack of these {P} policies on the protocol's {n_eps} episodes "
                        f"of seed {seed}")
    nominal = _play(task, policies, P, lambda o, eps, t, physics: np.zeros(
        (P * len(eps), task.force_dim)), reset_seeds, physics_threads)
    check_same_nominal(nominal, got["cost"].to_numpy().reshape(P, n_eps), "result",
                       f"<attack of {task.name} at {result.bound:g} N>")
    family = _family_episodes(task, policies, result.bound, reset_seeds, physics_threads)
    episodes_ = with_worst(pd.concat([base, family], ignore_index=True),
                           family_conditions(task))
    return replace(result, episodes=episodes_)


def check_same_nominal(played, published, key: str, shown: str) -> None:
    """Nominal costs played again for an attack that joins a published one (the family, more
    attacker seeds) equal the published ones to 1e-9: the same policies, in the same order,
    on the same episodes and install. Otherwise one line saying how far apart they are."""
    played = np.asarray(played, dtype=np.float64)
    published = np.asarray(published, dtype=np.float64)
    if played.shape == published.shape and np.allclose(played, published, rtol=0, atol=1e-9):
        return
    apart = (f"they differ by up to {float(np.abs(played - published).max()):.3g}"
             if played.shape == published.shape else
             f"{played.size} costs against {published.size}")
    raise bad_value(key, shown, f"the nominal costs these policies play now ({apart}: other "
                    "policies, their order, or another install)")


def _play(task, users: _Stack, k: int, force, reset_seeds: np.ndarray,
          physics_threads: int | None) -> np.ndarray:
    """Discounted costs ``[k, episodes]``: network set ``i`` of ``users`` plays every
    episode, a chunk of episodes of all ``k`` sets at a time (rows ``[k, chunk]``);
    ``force(obs [k, chunk, obs], episode indices, t, physics)`` gives the forces of every
    row (``physics``: the engine, for a force computed from its state)."""
    episodes, T = len(reset_seeds), task.max_episode_steps
    chunk = max(1, min(episodes, (EVAL_ROWS if has_kernel(task) else GYM_ROWS) // k))
    # an episode that terminates early scores 0 from then on (GymnasiumBatch.step)
    physics = make_physics(task, k * chunk, nthread=physics_threads)
    out = np.empty((k, episodes))
    for start in range(0, episodes, chunk):
        eps = np.arange(start, min(start + chunk, episodes))
        m = k * len(eps)
        obs = physics.reset(np.tile(reset_seeds[eps], k), None, np.ones(m), np.ones(m))
        costs = np.empty((m, T))
        for t in range(T):
            o = torch.from_numpy(obs.astype(np.float32)).reshape(k, len(eps), -1)
            with torch.no_grad():
                physics.set_forces(force(o, eps, t, physics))
                u = users(users.params, o).reshape(m, -1).numpy()
            obs, costs[:, t] = physics.step(u)
        out[:, eps] = discounted_cost(costs, GAMMA).reshape(k, len(eps))
    return out
