"""The worst case for an attacked bundle (docs/attack.md, "The worst case"):
`python recipes/worst_case.py results/paper [env=pusher] [algo=mmddpg]` plays each attacked
run's task family of state-feedback attackers on the attack's own episodes and bounds, from
the bundled user actors (evaluation only: the trained attackers' rows stay as published),
and writes the family, the worst case and their metrics into the bundle.

`python recipes/worst_case.py results/paper env=pusher bound=2 seeds=2,3 [algo=...]` trains
attackers of more seeds at one bound instead, at the runs' own attack settings, each (env,
algo)'s batch as it was attacked, and adds them to the trained attacker and the worst case
(``bundle.attack_seeds_bundle``; docs/attack.md, "Budget and seeds").

Then `recipes/report.py bundle=<bundle>` and `recipes/claims.py bundle=<bundle>` again."""

import sys
import time

import torch

from mmddpg_rl.bundle import attack_family_bundle, attack_seeds_bundle
from mmddpg_rl.errors import ConfigError


def main(argv: list[str]) -> int:
    args = [a for a in argv if "=" not in a]
    opts = dict(a.split("=", 1) for a in argv if "=" in a)
    unknown = sorted(set(opts) - {"env", "algo", "bound", "seeds"})
    more = "seeds" in opts or "bound" in opts
    if len(args) != 1 or unknown or (more and not {"env", "bound", "seeds"} <= set(opts)):
        print("usage: python recipes/worst_case.py <bundle> [env=<task>[,...]] "
              "[algo=<algo>[,...]]\n"
              "       python recipes/worst_case.py <bundle> env=<task> bound=<N> "
              "seeds=<seed>[,...] [algo=<algo>[,...]]", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    split = (lambda key: opts[key].split(",") if key in opts else None)
    t0 = time.time()
    try:
        if more:
            try:
                bound, seeds = float(opts["bound"]), [int(x) for x in split("seeds")]
            except ValueError:
                raise ConfigError(f"bound={opts['bound']!r} seeds={opts['seeds']!r}: a "
                                  "number of newtons and a list of integer seeds") from None
            out = attack_seeds_bundle(args[0], env=opts["env"], bound=bound,
                                      attacker_seeds=seeds, algos=split("algo"),
                                      progress=True)
        else:
            out = attack_family_bundle(args[0], envs=split("env"), algos=split("algo"),
                                       progress=True)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    done = "attacked with more seeds" if more else "given the worst case"
    print(f"bundle {args[0]}: {len(out['updated'])} runs {done}, "
          f"{len(out['skipped'])} not attacked ({(time.time() - t0) / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
