"""Seeds trained together: the batched update is each seed's own update, nothing leaks.

The strongest check is exact: K seeds updated together give, seed by seed, the losses and
parameters that the plain single-run update gives each seed on its own from the same state
and minibatch (same loss code under ``torch.vmap``, one fused Adam over stacked leaves).
"""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict

from conftest import compose, run_recipe, tiny_overrides
from mmddpg_rl.algorithms import REGISTRY, get_algorithm
from mmddpg_rl.checkpoint import load_checkpoint, resolve_checkpoint
from mmddpg_rl.envs import make_env
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.objectives import FusedSoftUpdate
from mmddpg_rl.seed_batch import (PerSeedSampler, SeedBatchLoss, SeedLayout, make_buffer, sample,
                                  stack_parts)
from mmddpg_rl.trainer import make_optimizer, train, train_seeds, update
from torchrl.objectives.utils import ValueEstimators

K, B = 3, 16


def _setup(algo_name: str, *extra):
    cfg = compose([f"algo={algo_name}", "env=reacher", *extra])
    algo = get_algorithm(algo_name)
    env = make_env("reacher", seed=0, adversary_force=algo.uses_force, init_tracker=False)
    members = []
    for seed in range(K):
        torch.manual_seed(seed)
        members.append(algo.build(cfg, env))
    stacked = stack_parts(algo.build(cfg, env), members)
    for p in (*members, stacked):
        p.loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.algo.gamma)
    return cfg, env, members, stacked


def _batches(env, n: int) -> TensorDict:
    """n updates' worth of minibatches for K seeds, [n, K, B], from random transitions."""
    torch.manual_seed(100)
    data = env.rollout(n * K * B, break_when_any_done=False)  # random actions
    return data[torch.randperm(n * K * B)].reshape(n, K, B)


def _train_both(algo_name: str, updates: int = 3, perturb=None, *extra, alone: bool = True):
    cfg, env, members, stacked = _setup(algo_name, *extra)
    batches = _batches(env, updates)
    if perturb is not None:
        batches = perturb(batches.clone())
    plain = []
    for i, parts in enumerate(members if alone else ()):
        opt, upd = make_optimizer(parts), FusedSoftUpdate(parts.loss, tau=cfg.algo.tau)
        plain.append([update(parts, opt, upd, batches[u, i], u) for u in range(updates)])
    batched_parts = replace(stacked, loss=SeedBatchLoss(stacked.loss))
    opt, upd = make_optimizer(stacked), FusedSoftUpdate(stacked.loss, tau=cfg.algo.tau)
    together = [update(batched_parts, opt, upd, batches[u], u, seeds=K)
                for u in range(updates)]
    return members, stacked, plain, together


#: Per algorithm: a non-default schedule to cover, and no noise drawn inside the loss (a seed
#: of the batch draws its own, so it cannot equal the lone run's draw; tested in test_td3).
BATCH_EXTRA = {"rarl": ["algo.alternate_every=2"], "td3": ["algo.policy_noise=0"]}


@pytest.mark.parametrize("algo", sorted(REGISTRY))
def test_batched_update_is_each_seeds_own_update(algo):
    extra = BATCH_EXTRA.get(algo, [])
    members, stacked, plain, together = _train_both(algo, 3, None, *extra)
    for u, out in enumerate(together):
        for i in range(K):
            for key, value in plain[i][u].items():
                torch.testing.assert_close(out[key][i], value, rtol=1e-5, atol=1e-6, equal_nan=True,
                                           msg=f"{key} seed {i} update {u}")
    state = stacked.loss.state_dict()
    for i, parts in enumerate(members):
        mine_all = SeedLayout(stacked).slice({"loss": state}, i)["loss"]  # row-major
        for key, value in parts.loss.state_dict().items():
            mine = mine_all[key]
            # Adam's first steps are ±lr whatever the gradient's size, so a last-bit
            # difference (bmm vs mm) in a near-zero gradient moves a weight by up to
            # ~1e-5 here; a leak or a wrong gradient would move it by ~lr = 1e-3.
            torch.testing.assert_close(mine, value, rtol=1e-4, atol=5e-5, msg=f"{key} seed {i}")


def test_perturbing_one_seeds_data_changes_no_other_seed():
    def perturb(b):
        b.get(("next", "cost"))[:, 1] += 5.0
        b.get("observation")[:, 1] = b.get("observation")[:, 1].flip(-1)
        return b

    _, base, _, _ = _train_both("mmddpg", 2, alone=False)
    _, moved, _, _ = _train_both("mmddpg", 2, perturb, alone=False)
    changed = {i: False for i in range(K)}
    for key, value in base.loss.state_dict().items():
        other = moved.loss.state_dict()[key]
        if value.ndim == 0:  # gamma, shared by construction
            continue
        for i in range(K):
            if i != 1:
                assert torch.equal(value[i], other[i]), (key, i)
            changed[i] |= not torch.equal(value[i], other[i])
    assert changed == {0: False, 1: True, 2: False}


def test_per_seed_sampler_never_mixes_seeds():
    buffer = make_buffer(100, 8, 4)
    for t in range(20):
        buffer.extend(TensorDict({"x": torch.arange(4.0).unsqueeze(0) + 100 * t},
                                 batch_size=[1, 4]))
    assert isinstance(buffer.sampler, PerSeedSampler)
    for _ in range(5):
        x = sample(buffer, 4).get("x")
        assert x.shape == (4, 8)
        assert torch.equal(x % 100, torch.arange(4.0).unsqueeze(-1).expand(4, 8))
        assert len(set((x[0] // 100).tolist())) > 1  # rows drawn, not one fixed row


def test_exploration_noise_is_independent_per_seed():
    cfg, env, members, stacked = _setup("mmddpg")
    benv = make_env("reacher", seed=[0, 1, 2], num_envs=K)
    torch.manual_seed(0)
    data = benv.rollout(100, stacked.policy, break_when_any_done=False)  # [K, T]
    # OU state per seed; its innovations x[t+1] - (1 - θ·dt)·x[t] are iid per seed
    x = data.get("_ou_noise_user")
    ex = cfg.algo.exploration
    innovations = (x[:, 1:] - (1 - ex.theta * ex.dt) * x[:, :-1]).reshape(K, -1)
    corr = torch.corrcoef(innovations)  # ~200 draws each: |corr| ~ 0.07 when independent
    assert (corr - torch.eye(K)).abs().max() < 0.4, corr
    assert innovations.std(dim=1).min() > 0
    # and the actions are each seed's own actor: zero noise reproduces the lone actor
    obs = data.get("observation")[:, :5]
    acts = stacked.policy.module[0](TensorDict({"observation": obs.transpose(0, 1)},
                                               batch_size=[5, K]).transpose(0, 1))
    for i, parts in enumerate(members):
        lone = parts.user_actor(TensorDict({"observation": obs[i]}, batch_size=[5]))
        torch.testing.assert_close(acts.get(("user", "action"))[i], lone.get(("user", "action")))
    benv.close()


def test_instances_reset_like_lone_envs():
    together = make_env("pusher", seed=[4, 7], num_envs=2)
    obs = together.reset().get("observation")
    for i, seed in enumerate((4, 7)):
        alone = make_env("pusher", seed=seed)
        torch.testing.assert_close(obs[i], alone.reset().get("observation"))
        alone.close()
    together.close()


def test_seeds_start_from_their_lone_run_networks(tmp_path, new_store):
    common = dict(total_steps=60, learning_starts=60, checkpoint_every=1000, log_every=30)
    ids = train_seeds(compose(["algo=rarl", "seeds=[3,5]", *tiny_overrides(
        tmp_path / "b", new_store(tmp_path / "b"), **common)]))
    for seed, run_id in zip((3, 5), ids):
        lone = train(compose(["algo=rarl", f"seed={seed}", *tiny_overrides(
            tmp_path / f"l{seed}", new_store(tmp_path / f"l{seed}"), **common)]))
        a, _, _ = load_checkpoint(tmp_path / "b" / "ck" / run_id)
        b, _, _ = load_checkpoint(tmp_path / f"l{seed}" / "ck" / lone)
        assert a["loss"].keys() == b["loss"].keys()
        for key in a["loss"]:
            assert torch.equal(a["loss"][key], b["loss"][key]), (seed, key)


def test_recipe_trains_seeds_together_and_each_resumes_alone(tmp_path, store):
    args = ["env=pusher", "algo=mmddpg", "seeds=[0,1]",
            *tiny_overrides(tmp_path, store, total_steps=300, checkpoint_every=100)]
    out = run_recipe("train.py", args, tmp_path).stdout
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=store)
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert len(runs) == 2 and all(r.info.run_id in out for r in runs)
    by_seed = {r.data.params["seed"]: r for r in runs}
    assert set(by_seed) == {"0", "1"}
    for seed, run in by_seed.items():
        assert run.info.status == "FINISHED"
        assert run.data.params["seeds"] == "None"  # logged exactly as a lone run's config
        assert run.data.tags["seeds_trained_together"] == "0,1"
        for key in ("train/loss_user", "train/M1", "train/episode_discounted_cost"):
            assert key in run.data.metrics, key
        hist = client.get_metric_history(run.info.run_id, "train/episode_cost")
        assert [m.step for m in hist] == [100, 200, 300]  # Pusher: 100-step episodes
    # per-seed metrics differ (own data, own networks)
    assert by_seed["0"].data.metrics["train/M1"] != by_seed["1"].data.metrics["train/M1"]

    # seed 1's periodic checkpoint is a single-run checkpoint: resume it alone, further
    run1 = by_seed["1"].info.run_id
    ckpt = resolve_checkpoint(tmp_path / "ck" / run1 / "step_000000200")
    meta = json.loads((ckpt / "meta.json").read_text())
    assert meta["config"]["seed"] == 1 and meta["config"]["seeds"] is None
    assert len(meta["env_reset_rng"]) == 1
    run_recipe("train.py", [f"resume={ckpt}", "total_steps=400", "progress=log"], tmp_path)
    run = client.get_run(run1)
    assert run.info.status == "FINISHED"
    hist = client.get_metric_history(run1, "train/episode_cost")
    assert [m.step for m in hist] == [100, 200, 300, 400]
    state, meta, _ = load_checkpoint(tmp_path / "ck" / run1)
    assert meta["counters"]["step"] == 400


@pytest.mark.parametrize("value,needle", [("[1,1]", "distinct"), ("[]", "non-empty"),
                                           ("[-1]", ">= 0")])
def test_seeds_bad_input_is_a_clear_error(tmp_path, store, value, needle):
    with pytest.raises(ConfigError, match=rf"seeds=.*{needle}"):
        train(compose([f"seeds={value}", *tiny_overrides(tmp_path, store)]))
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=store)
    assert not client.search_runs([e.experiment_id for e in client.search_experiments()])


def test_seed_and_seeds_together_is_a_clear_error(tmp_path, store):
    cfg = compose(["seed=3", "seeds=[0,1]", *tiny_overrides(tmp_path, store)])
    with pytest.raises(ConfigError, match=r"seed=3 .*seeds=\[0, 1\]"):
        train(cfg, explicit=["seed", "seeds"])


def test_batch_resumes_as_a_batch_exactly(tmp_path, store, new_store):
    """Stop a batch half way, resume its seeds' checkpoints together: an unbroken batch's
    parameters, bit for bit, and each run's metrics continue without gaps."""
    common = ["algo=mmddpg", "seeds=[0,2]"]
    ref_uri = new_store(tmp_path / "ref")
    ref = train_seeds(compose([*common, *tiny_overrides(tmp_path / "ref", ref_uri,
                                                          total_steps=400)]))
    first = train_seeds(compose([*common, *tiny_overrides(tmp_path, store, total_steps=200)]))
    ckpts = [str(tmp_path / "ck" / run_id) for run_id in first]
    cfg = compose(["algo=mmddpg", f"resume=[{','.join(ckpts)}]", "total_steps=400",
                   *tiny_overrides(tmp_path, store, total_steps=400)])
    assert train(cfg, explicit=["resume", "total_steps"]) == ",".join(first)
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=store)
    for ref_id, run_id in zip(ref, first):
        want, _, _ = load_checkpoint(tmp_path / "ref" / "ck" / ref_id)
        got, meta, _ = load_checkpoint(tmp_path / "ck" / run_id)
        assert meta["counters"]["step"] == 400
        for key, value in want["loss"].items():
            assert torch.equal(value, got["loss"][key]), key
        hist = client.get_metric_history(run_id, "train/episode_cost")
        assert [m.step for m in hist] == list(range(50, 401, 50))
        assert client.get_run(run_id).info.status == "FINISHED"


def test_batch_resume_needs_one_batch_at_one_step(tmp_path, store):
    ids = train_seeds(compose(["algo=ddpg", "seeds=[0,1]", *tiny_overrides(
        tmp_path, store, total_steps=200, checkpoint_every=100)]))
    a = tmp_path / "ck" / ids[0] / "step_000000100"
    b = tmp_path / "ck" / ids[1]  # its latest: step 200
    with pytest.raises(ConfigError, match="at one step"):
        train(compose(["algo=ddpg", f"resume=[{a},{b}]", *tiny_overrides(tmp_path, store)]),
              explicit=["resume"])
