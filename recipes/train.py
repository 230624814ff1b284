"""Train one (env, algo, seed) run: `python recipes/train.py env=reacher algo=mmddpg seed=0`.

Hydra composes conf/train.yaml; `-m ... seed='range(10)'` sweeps seeds. Runs land in the
MLflow store given by `mlflow.tracking_uri` (default: the project's SQLite database). Under
Slurm a requeued job resumes the run(s) it was training (mmddpg_rl.requeue).
"""

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from mmddpg_rl.config import register_configs
from mmddpg_rl.errors import ConfigError, RunFailed, Terminated
from mmddpg_rl.requeue import AlreadyFinished, requeued
from mmddpg_rl.sweeps import job_tags
from mmddpg_rl.trainer import train

register_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> None:
    explicit = [o.split("=", 1)[0] for o in HydraConfig.get().overrides.task]
    with open_dict(cfg):  # multirun jobs: nest under the sweep's parent run
        cfg.mlflow.tags.update(job_tags())
    try:
        # here, not in train(): a run's config alone says what train() does, the
        # environment of a job is read by its entry point
        cfg, explicit = requeued(cfg, explicit)
        run_id = train(cfg, explicit)
    except AlreadyFinished as done:  # a requeue after the job's training had ended
        print(f"{done}", file=sys.stderr)
        run_id = ", ".join(done.run_ids)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except RunFailed as err:  # e.g. diverged: the MLflow run is FAILED
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    except Terminated as err:  # SIGTERM: the MLflow run is KILLED, resumable
        print(f"{err}", file=sys.stderr)
        sys.exit(err.exit_code)
    print(f"mlflow run id: {run_id}")


if __name__ == "__main__":
    main()
