"""Fingerprints of tiny worst-case attacks, for tests/test_bitwise.py.

Run as ``python attack_probe.py`` with whichever ``mmddpg_rl`` is first on ``PYTHONPATH``
(this checkout's, or the attack baseline commit's exported copy). Each case attacks two
fixed user policies (drawn from fixed seeds) at one bound and prints ``<case> <sha256>``
over the attack's per-episode costs and its attackers' training curve: what the published
attack tables are made of. Reacher steps the batched kernel; Hopper (early termination) the
Gymnasium engine. This file must keep working against the baseline's code.
"""

from __future__ import annotations

import hashlib
import os
import sys

os.environ.setdefault("RL_WARNINGS", "0")

CASES = {"reacher": 50.0, "hopper": 2.0}


def main() -> None:
    import torch

    import mmddpg_rl
    from mmddpg_rl.envs import make_gym_env, task_spec
    from mmddpg_rl.evaluation.attack import AttackSettings, attack
    from mmddpg_rl.models import make_actor

    torch.set_num_threads(1)
    print("module", os.path.dirname(mmddpg_rl.__file__))
    settings = AttackSettings(steps=160, learning_starts=60, batch_size=16, episodes=2)
    for env, bound in CASES.items():
        gym_env = make_gym_env(task_spec(env))
        obs_dim = gym_env.observation_space.shape[0]
        box = gym_env.action_space
        users = []
        for seed in (11, 12):
            torch.manual_seed(seed)
            users.append(make_actor(obs_dim, torch.as_tensor(box.low), torch.as_tensor(box.high),
                                    out_key=("user", "action")))
        result = attack(env, users, bound=bound, settings=settings)
        h = hashlib.sha256()
        for frame in (result.episodes, result.train_curve):
            h.update(frame.to_csv(index=False, float_format="%.17g").encode())
        print(env, h.hexdigest())


if __name__ == "__main__":
    sys.exit(main())
