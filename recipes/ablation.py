"""Run an ablation's variants as studies and export each finished piece.

`python recipes/ablation.py` (MMDDPG's normaliser ablation, conf/ablation.yaml); rerun to
continue; `export_only=true` rewrites results/ablations/<name>/ from the store.
"""

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from mmddpg_rl.ablation import run_ablation
from mmddpg_rl.ablation_results import export, provenance
from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError

register_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="ablation")
def main(cfg: DictConfig) -> None:
    failed = []
    try:
        if not cfg.export_only:
            failed = run_ablation(cfg, Path(HydraConfig.get().runtime.output_dir) / "logs",
                                  export=(lambda *_: export(cfg, provenance=provenance(cfg)))
                                  if cfg.export else None)
        elif not cfg.dry_run:
            print(f"results in {export(cfg, provenance=provenance(cfg))}")
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    if failed:
        print(f"error: {len(failed)} pieces failed: {failed}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
