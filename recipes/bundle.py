"""Results bundles: `python recipes/bundle.py export study=<name> [envs=[..] algos=[..]]`
writes the study's finished, evaluated runs from the MLflow store into results/<name>/;
`python recipes/bundle.py import bundle=results/<name>` creates them in a store, in the
bundle's own experiment `bundle-<name>` (`make ui`); `attack bundle=...` runs the attack
protocol on bundled policies (docs/attack.md), `calibrate bundle=...` plays them on SPEC §6's
reference episodes, and `scrub bundle=...` removes the machine paths older exports wrote into
run.json. Every bundle is read as a stranger's files (mmddpg_rl.bundle_format). See
docs/bundle.md.
"""

import sys

import hydra
from omegaconf import DictConfig

from mmddpg_rl.bundle import run_bundle_command
from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.runtime import apply_torch_threads_noted

register_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="bundle")
def main(cfg: DictConfig) -> None:
    try:
        apply_torch_threads_noted(cfg.torch_threads)
        print(run_bundle_command(cfg))
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    # `bundle.py export ...` reads as `bundle.py action=export ...`
    if len(sys.argv) > 1 and "=" not in sys.argv[1] and not sys.argv[1].startswith("-"):
        sys.argv[1] = f"action={sys.argv[1]}"
    main()
