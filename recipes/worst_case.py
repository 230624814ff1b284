"""The worst case for an attacked bundle (docs/attack.md, "The worst case"):
`python recipes/worst_case.py results/paper [env=pusher] [algo=mmddpg]` plays each attacked
run's task family of state-feedback attackers on the attack's own episodes and bounds, from
the bundled user actors (evaluation only: the trained attackers' rows stay as published),
and writes the family, the worst case and their metrics into the bundle. Then
`recipes/report.py bundle=<bundle>` and `recipes/claims.py bundle=<bundle>` again."""

import sys
import time

import torch

from mmddpg_rl.bundle import attack_family_bundle
from mmddpg_rl.errors import ConfigError


def main(argv: list[str]) -> int:
    args = [a for a in argv if "=" not in a]
    opts = dict(a.split("=", 1) for a in argv if "=" in a)
    unknown = sorted(set(opts) - {"env", "algo"})
    if len(args) != 1 or unknown:
        print("usage: python recipes/worst_case.py <bundle> [env=<task>[,...]] "
              "[algo=<algo>[,...]]", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    split = (lambda key: opts[key].split(",") if key in opts else None)
    t0 = time.time()
    try:
        out = attack_family_bundle(args[0], envs=split("env"), algos=split("algo"),
                                   progress=True)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"bundle {args[0]}: {len(out['updated'])} runs given the worst case, "
          f"{len(out['skipped'])} not attacked ({(time.time() - t0) / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
