"""The registry: every algorithm in one place, every list of algorithms from it, and no loss
entry that trains nothing."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from conftest import ROOT, compose, study_config
from mmddpg_rl import report
from mmddpg_rl.algorithms import REGISTRY, Parts, get_algorithm, paper_algorithms
from mmddpg_rl.envs import make_env
from mmddpg_rl.trainer import make_optimizer, update


def test_every_algorithm_has_one_yaml_and_every_list_comes_from_the_registry():
    yamls = {p.stem for p in (ROOT / "conf" / "algo").glob("*.yaml")}
    assert yamls == set(REGISTRY)
    assert set(report.ALGO_ORDER) == set(REGISTRY)
    assert report.ALGO_ORDER[0] == report.REFERENCE == "mmddpg"
    assert {report.algo_label(a) for a in REGISTRY} == {a.label for a in REGISTRY.values()}
    assert list(study_config([]).algos) == paper_algorithms()  # the study's default
    assert {"ddpg", "mmddpg", "rarl", "pr_ddpg", "nr_ddpg"} <= set(paper_algorithms())
    for name, algo in REGISTRY.items():
        assert compose([f"algo={name}"]).algo.name == name
        assert algo.config.__doc__


class _Loss(torch.nn.Module):
    """A stand-in loss: one parameter, and an extra ``loss_*`` entry when asked."""

    out_keys = ["loss_user"]

    def __init__(self, stray: bool):
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(()))
        self.stray = stray

    def critic_losses(self, batch):
        return {"loss_forgotten": self.w * 2} if self.stray else {}

    def actor_losses(self, batch):
        return {"loss_user": self.w ** 2}


class _NoTargets:
    def step(self):
        pass


def _parts(stray: bool) -> Parts:
    loss = _Loss(stray)
    return Parts(loss=loss, policy=None, user_actor=None,
                 groups={"user": ([loss.w], 0.1)}, loss_groups={"loss_user": "user"})


def test_a_loss_entry_no_group_takes_is_an_error():
    parts = _parts(stray=False)
    update(parts, make_optimizer(parts), _NoTargets(), TensorDict(), 0)
    parts = _parts(stray=True)
    with pytest.raises(RuntimeError, match="loss_forgotten"):
        update(parts, make_optimizer(parts), _NoTargets(), TensorDict(), 0)
    loss = _Loss(False)
    with pytest.raises(ValueError, match="every loss entry must train a group"):
        Parts(loss=loss, policy=None, user_actor=None, groups={"user": ([loss.w], 0.1)},
              loss_groups={"loss_user": "user", "loss_critic": "user"})


@pytest.mark.parametrize("algo", sorted(REGISTRY))
def test_declared_losses_are_what_each_loss_returns(algo):
    spec = get_algorithm(algo)
    env = make_env("reacher", seed=0, adversary_force=spec.uses_force, init_tracker=False)
    parts = spec.build(compose([f"algo={algo}"]), env)
    batch = env.rollout(8, break_when_any_done=False)
    out = {**parts.loss.critic_losses(batch), **parts.loss.actor_losses(batch)}
    assert sorted(k for k in out if k.startswith("loss_")) == sorted(parts.loss.out_keys)
    assert type(parts.loss).__doc__
    env.close()


@pytest.mark.parametrize("algo", ["ddpg", "mmddpg", "rarl", "pr_ddpg", "nr_ddpg", "td3"])
def test_the_plain_reference_computes_each_algorithms_losses(algo):
    """bench/_plain.py runs each algorithm's plain-PyTorch update (bench/_plain_losses.py);
    on the loss's own weights and one batch it gives the loss's values. Every paper
    algorithm has one: the speed bench compares them all."""
    import sys

    sys.path.insert(0, str(ROOT / "bench"))
    import _plain

    assert {a for a, spec in REGISTRY.items() if spec.paper} <= set(_plain.ALGOS)
    assert algo in _plain.ALGOS
    critic, actor = _plain.check_against_ours(algo, "reacher")
    assert critic < 1e-5 and actor < 1e-5


@pytest.mark.parametrize("algo,key,value,loss", [
    ("mmddpg", "eps", 0.0, "FractionalMinimaxLoss"), ("mmddpg", "floor", -1.0,
                                                     "FractionalMinimaxLoss"),
    ("td3", "noise_clip", -0.5, "TD3CostLoss"), ("nr_ddpg", "alpha", 1.5, "ActionRobustLoss")])
def test_a_config_key_and_its_loss_argument_are_refused_by_one_rule(algo, key, value, loss):
    """Each rule is declared once, by the loss (``ARGS``): the config refuses ``algo.<key>``
    and the loss's constructor refuses ``<key>`` in the same words."""
    from mmddpg_rl import objectives
    from mmddpg_rl.validation import validate
    from mmddpg_rl.errors import ConfigError

    rules = getattr(objectives, loss).ARGS
    with pytest.raises(ConfigError) as err:
        validate(compose([f"algo={algo}", f"algo.{key}={value}"]))
    assert str(err.value) == f"algo.{key}={value!r} is not allowed: {rules[key].allowed}"
    parts = get_algorithm(algo).build(compose([f"algo={algo}"]),
                                      make_env("reacher", adversary_force=get_algorithm(
                                          algo).uses_force, init_tracker=False))
    net = {"FractionalMinimaxLoss": lambda m: (m.user_actor, m.adversary_actor, m.cost_critic,
                                               m.disturbance_critic),
           "TD3CostLoss": lambda m: (m.user_actor, m.critic1, m.critic2),
           "ActionRobustLoss": lambda m: (m.user_actor, m.adversary_actor, m.critic)}[loss]
    extra = {"TD3CostLoss": dict(action_low=-torch.ones(2), action_high=torch.ones(2)),
             "ActionRobustLoss": dict(mode="nr")}.get(loss, {})
    with pytest.raises(ConfigError) as err:
        getattr(objectives, loss)(*net(parts.loss), **extra, **{key: value})
    assert str(err.value) == f"{key}={value!r} is not allowed: {rules[key].allowed}"
