"""Does more budget or more attacker seeds pay for the trained attacker? (docs/attack.md,
"Budget and seeds: measured"). `python recipes/attack_budget.py` attacks two published
policies per task (MMDDPG and NR-DDPG, seed 0, from results/paper) at the task's largest
attack bound two ways beside the published attack (``published``: the default budget,
attacker seeds 0 and 1, in the batch of ten) and writes results/attack_budget/<env>.csv:

- ``seeds``: the default budget with attacker seeds (2, 3): do more seeds find more?
- ``budget``: attacker seeds (0, 1) at twice the steps (40,000, 5,000 random).

(The two policies are one batch of two: other resets and initialisations than the published
batch of ten, statistically the same attacker.) Each row: the variant, the policy, the
attacker seed, the mean discounted cost over the 100 evaluation episodes and the nominal
mean. One process, torch threads 1.
"""

import sys
import time
from pathlib import Path

import pandas as pd
import torch

from mmddpg_rl.bundle import load_user_actor
from mmddpg_rl.envs import task_spec
from mmddpg_rl.evaluation.attack import AttackSettings, attack

ROOT = Path(__file__).resolve().parents[1]
POLICIES = (("mmddpg", 0), ("nr_ddpg", 0))
VARIANTS = {"seeds": AttackSettings(attacker_seeds=(2, 3)),
            "budget": AttackSettings(steps=40_000)}
#: what `python recipes/attack_budget.py <env>` runs (``VARIANTS`` names as more arguments:
#: `... pusher seeds budget`; none: every variant)


def main(envs: list[str], variants: list[str]) -> None:
    torch.set_num_threads(1)
    out_dir = ROOT / "results" / "attack_budget"
    out_dir.mkdir(parents=True, exist_ok=True)
    for env in envs:
        bound = task_spec(env).default_attack_bounds[-1]
        actors = [load_user_actor(ROOT / "results" / "paper", env, a, s)[0] for a, s in POLICIES]
        rows = []
        for algo, seed in POLICIES:
            e = pd.read_parquet(ROOT / "results" / "paper" / "runs" / env / algo /
                                f"seed{seed}" / "attack_episodes.parquet")
            e = e[e.bound == bound]
            nominal = e[e.condition == "nominal"]["cost"].mean()
            per_seed = e[e.condition == "attacker"].groupby("attacker_seed")["cost"].mean()
            for s, cost in per_seed.items():
                rows.append({"env": env, "bound": bound, "variant": "published", "steps": 20_000,
                             "algo": algo, "seed": seed, "attacker_seed": int(s), "cost": cost,
                             "nominal": nominal, "rise": cost / nominal - 1, "minutes": 0.0})
        for name, settings in VARIANTS.items():
            if variants and name not in variants:
                continue
            t0 = time.time()
            r = attack(env, actors, bound=bound, settings=settings)
            e = r.episodes
            nominal = e[e.condition == "nominal"].groupby("policy")["cost"].mean()
            per = e[e.condition == "attacker"].groupby(["policy", "attacker_seed"])["cost"].mean()
            for (p, s), cost in per.items():
                rows.append({"env": env, "bound": bound, "variant": name,
                             "steps": settings.steps, "algo": POLICIES[p][0],
                             "seed": POLICIES[p][1], "attacker_seed": int(s), "cost": cost,
                             "nominal": nominal[p], "rise": cost / nominal[p] - 1,
                             "minutes": (time.time() - t0) / 60})
            pd.DataFrame(rows).to_csv(out_dir / f"{env}.csv", index=False)
            print(f"{env} {name}: {(time.time() - t0) / 60:.1f} min", flush=True)


if __name__ == "__main__":
    args = sys.argv[1:]
    main([a for a in args if a not in VARIANTS] or ["pusher", "reacher"],
         [a for a in args if a in VARIANTS])
