"""How strong the attacker is at a given width: the attack protocol at its defaults on one
published policy, with only the attacker's hidden sizes changed (docs/attack.md, "Width").

``python bench/attack_width.py --env reacher --width 128 --bounds 100 [--bundle
results/paper --algo ddpg --seed 0] [--threads 1]``

Prints one JSON line per bound: the nominal, random and attacker mean costs, the attacker's
rise over nominal and the minutes it took.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from mmddpg_rl.bundle import load_user_actor
from mmddpg_rl.evaluation.attack import AttackSettings, attack


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="reacher")
    p.add_argument("--width", type=int, default=128, help="both hidden layers' size")
    p.add_argument("--bounds", type=float, nargs="+", default=[100.0])
    p.add_argument("--bundle", default="results/paper")
    p.add_argument("--algo", default="ddpg")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    user = load_user_actor(args.bundle, args.env, args.algo, args.seed)[0]
    settings = AttackSettings(hidden=(args.width, args.width))
    for bound in args.bounds:
        t0 = time.perf_counter()
        mean = attack(args.env, [user], bound=bound, settings=settings).summary().set_index(
            "condition")["mean"]
        print(json.dumps({
            "env": args.env, "width": args.width, "bound": bound,
            **{c: round(float(mean[c]), 3) for c in mean.index},
            "attacker_rise": round(float(mean["attacker"] / mean["nominal"] - 1), 4),
            "minutes": round((time.perf_counter() - t0) / 60, 2)}), flush=True)


if __name__ == "__main__":
    main()
