"""The paper's claims, checked: `python recipes/claims.py bundle=results/<name>` writes
<bundle>/CLAIMS.md (each claim quoted, its statistics with seed-bootstrap CIs, a verdict by
the rule in mmddpg_rl/claims/rule.py)."""

import sys

import hydra
from omegaconf import DictConfig

from mmddpg_rl.claims import write_claims
from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError, bad_value

register_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="claims")
def main(cfg: DictConfig) -> None:
    try:
        if not cfg.bundle:
            raise bad_value("bundle", cfg.bundle, "a results bundle directory, e.g. "
                            "bundle=results/paper")
        path = write_claims(cfg.bundle, cfg.output, reps=cfg.bootstrap_reps,
                            seed=cfg.bootstrap_seed, confidence=cfg.confidence)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    print(f"claims in {path}")


if __name__ == "__main__":
    main()
