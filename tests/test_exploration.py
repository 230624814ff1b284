"""One OU process per player: own state keys, independent noise, reset at episode start."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from mmddpg_rl.exploration import PlayerOUNoise


def _td(n_user=2, n_adv=2, init=False):
    return TensorDict({"user": {"action": torch.zeros(n_user)},
                       "adversary": {"action": torch.zeros(n_adv)},
                       "is_init": torch.tensor([init])}, [])


def test_players_have_their_own_state_and_independent_noise():
    torch.manual_seed(0)
    # equal action sizes: the stock module would silently share one process here
    user = PlayerOUNoise("user", Bounded(-1, 1, (2,)))
    adv = PlayerOUNoise("adversary", Bounded(-1, 1, (2,)))
    assert set(user.state_keys).isdisjoint(adv.state_keys)
    td = _td(init=True)
    us, ws = [], []
    for t in range(2000):
        td = adv(user(td))
        us.append(td["_ou_noise_user"].clone())
        ws.append(td["_ou_noise_adversary"].clone())
        td = td.exclude("is_init").set("is_init", torch.tensor([False]))
        td["user", "action"] = torch.zeros(2)
        td["adversary", "action"] = torch.zeros(2)
    u, w = torch.stack(us), torch.stack(ws)
    assert not torch.allclose(u, w)
    # increments of independent processes are uncorrelated
    du, dw = (u[1:] - u[:-1]).flatten(), (w[1:] - w[:-1]).flatten()
    corr = torch.corrcoef(torch.stack([du, dw]))[0, 1]
    assert abs(corr) < 0.1, corr


def test_sigma_is_scaled_to_the_bound_and_actions_are_clipped():
    torch.manual_seed(1)
    small = PlayerOUNoise("adversary", Bounded(-0.5, 0.5, (3,)), sigma=0.2, theta=0.15, dt=0.01)
    assert abs(small.ou.sigma - 0.1) < 1e-12  # 0.2 × half-range 0.5
    big = PlayerOUNoise("user", Bounded(-2, 2, (7,)))
    assert abs(big.ou.sigma - 0.4) < 1e-12
    td = TensorDict({"user": {"action": torch.full((7,), 1.99)}, "is_init": torch.tensor([True])}, [])
    for _ in range(500):
        td = big(td)
        assert td["user", "action"].abs().max() <= 2.0
        td["user", "action"] = torch.full((7,), 1.99)
        td["is_init"] = torch.tensor([False])


def test_noise_resets_at_episode_start():
    torch.manual_seed(2)
    ou = PlayerOUNoise("user", Bounded(-1, 1, (2,)))
    td = _td(init=True)
    for _ in range(50):
        td = ou(td)
        td["is_init"] = torch.tensor([False])
        td["user", "action"] = torch.zeros(2)
    assert td["_ou_steps_user"].item() == 50 and td["_ou_noise_user"].abs().sum() > 0
    td["is_init"] = torch.tensor([True])
    td = ou(td)
    # one fresh step from zero: the step counter restarts and the noise is a single increment
    assert td["_ou_steps_user"].item() == 1
    assert td["_ou_noise_user"].abs().max() < 0.2 * 0.1 * 5  # sigma·sqrt(dt) scale, 5 sd


def test_noise_state_persists_across_collector_steps_and_resets_per_episode():
    """Through TorchRL's Collector, as training runs it: one frame per iteration."""
    from torchrl.collectors import Collector

    from conftest import compose
    from mmddpg_rl.algorithms import get_algorithm
    from mmddpg_rl.envs import make_env

    torch.manual_seed(3)
    env = make_env("reacher", seed=3, adversary_force=True)
    parts = get_algorithm("mmddpg").build(compose(["algo=mmddpg"]), env)
    collector = Collector(env, parts.policy, frames_per_batch=1, total_frames=120)
    frames = torch.cat([d for d in collector])
    collector.shutdown()
    with torch.no_grad():  # the collector drops the "_"-prefixed OU state: recover the noise
        clean = parts.user_actor(frames.select("observation").clone())["user", "action"]
    noise = (frames["user", "action"] - clean)[:, 0]
    assert noise.abs().max() < 0.99  # never clipped here, so this is the OU noise itself
    # the process carries over from step to step (strongly autocorrelated) ...
    within = [t for t in range(1, 120) if not frames["is_init"][t].item()]
    a, b = noise[[t - 1 for t in within]], noise[within]
    assert torch.corrcoef(torch.stack([a, b]))[0, 1] > 0.8
    # ... and restarts with each episode (50 steps): back to one increment from zero
    assert frames["is_init"][[0, 50, 100]].all() and frames["is_init"].sum() == 3
    assert noise[[0, 50, 100]].abs().max() < 0.2 * 0.1 * 5
    assert noise[[49, 99]].abs().min() > noise[[0, 50, 100]].abs().max()


def test_the_short_step_is_torchrls_step_to_the_bit():
    """PlayerOUNoise's own step (issue 36) against TorchRL's generic one on the same state:
    the same noise, steps and clipped actions to the bit, over episodes that start at random,
    for one env, a batch of seeds and an attack's stack of envs."""
    from torchrl.modules import OrnsteinUhlenbeckProcessModule

    for batch, low in (((), -1.0), ((3,), -0.5), ((4,), -2.0)):
        spec = Bounded(low, -low, (*batch, 2))
        ou = PlayerOUNoise("user", spec, sigma=0.3)
        td_a = TensorDict({"user": TensorDict({"action": torch.zeros(*batch, 2)}, batch),
                           "is_init": torch.ones(*batch, 1, dtype=torch.bool)}, batch)
        td_b = td_a.clone()
        starts = torch.Generator().manual_seed(7)
        longest = 0
        for t in range(300):
            action = torch.rand(*batch, 2, generator=starts) * 2 * low - low
            init = torch.rand(*batch, 1, generator=starts) < 0.05
            for td in (td_a, td_b):
                td.set(("user", "action"), action.clone())
                td.set("is_init", init | (t == 0))
            torch.manual_seed(t)
            td_a = ou(td_a)
            torch.manual_seed(t)
            td_b = ou._clamped(OrnsteinUhlenbeckProcessModule.forward(ou, td_b))
            for key in ("_ou_noise_user", "_ou_steps_user", ("user", "action")):
                assert torch.equal(td_a.get(key), td_b.get(key)), (batch, t, key)
            longest = max(longest, int(td_a.get("_ou_steps_user").max()))
        assert longest > 20  # episodes ran long enough for the noise to build up
