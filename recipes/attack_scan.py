"""The measured attack bound: `python recipes/attack_scan.py task=pusher [seed=0]` attacks a
published policy (bundle=results/paper, algorithm=ddpg) at increasing bounds until the trained
attacker raises its cost by `threshold`; writes <output>/<env>.csv, .md and a figure."""

import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from mmddpg_rl.bundle import load_user_actor
from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.evaluation.attack_scan import scan_bounds, write_scan
from mmddpg_rl.provenance import git_commit
from mmddpg_rl.run_evaluation import attack_settings
from mmddpg_rl.runtime import apply_torch_threads_noted

register_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="attack_scan")
def main(cfg: DictConfig) -> None:
    try:
        apply_torch_threads_noted(cfg.torch_threads)
        bounds, settings = attack_settings(OmegaConf.to_container(cfg.attack), 0)
        actor, _ = load_user_actor(cfg.bundle, cfg.task, cfg.algorithm, cfg.seed)
        t0, code = time.time(), git_commit()  # the code it runs, whatever is committed meanwhile
        result = scan_bounds(cfg.task, actor, bounds=bounds, threshold=cfg.threshold,
                             settings=settings, stop_at_first=cfg.stop_at_first,
                             judge=cfg.judge,
                             progress=lambda line: print(line, flush=True))
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    command = "python recipes/attack_scan.py " + " ".join(sys.argv[1:])
    paths = write_scan(result, Path(cfg.output), source=f"{cfg.bundle} {cfg.task}/{cfg.algorithm}/"
                       f"seed{cfg.seed}", command=command, seconds=time.time() - t0,
                       code=code)
    print("\n".join(paths))


if __name__ == "__main__":
    main()
