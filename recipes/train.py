"""Train one (env, algo, seed) run: `python recipes/train.py env=reacher algo=mmddpg seed=0`.

Hydra composes conf/train.yaml; `-m ... seed='range(10)'` sweeps seeds. Runs land in the
MLflow store given by `mlflow.tracking_uri` (default: the project's SQLite database). Under
Slurm a requeued job resumes the run(s) it was training (mmddpg_rl.requeue).
"""

import json
import os
import shlex
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict

from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError, RunFailed, Terminated
from mmddpg_rl.requeue import AlreadyFinished, requeued
from mmddpg_rl.runtime import sweep_share
from mmddpg_rl.sweeps import job_tags
from mmddpg_rl.trainer import train

register_configs()


def run_dir(env: str, algo: str, seed, resume) -> str:
    """Hydra's output folder name, ``<env>/<algo>/seed<k>``: a resumed run's own, read from
    its checkpoint's config (the command line of a resume names no env or algo, so the
    defaults' names would be given). Only the name is read here; the checkpoint is checked
    where it is loaded, and an unreadable one leaves the default name to that error."""
    first = resume[0] if isinstance(resume, ListConfig) and len(resume) else resume
    if first:
        root = Path(str(first))
        metas = [root / "meta.json"] if (root / "meta.json").is_file() else \
            sorted(root.glob("step_*/meta.json"))
        try:
            stored = json.loads(metas[-1].read_text())["config"]
            env, algo, seed = stored["env"]["name"], stored["algo"]["name"], stored["seed"]
        except (IndexError, OSError, ValueError, KeyError, TypeError):
            pass
    return f"{env}/{algo}/seed{seed}"


OmegaConf.register_new_resolver("train_run_dir", run_dir, replace=True)


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> None:
    explicit = [o.split("=", 1)[0] for o in HydraConfig.get().overrides.task]
    with open_dict(cfg):  # multirun jobs: nest under the sweep's parent run
        cfg.mlflow.tags.update(job_tags())
    try:
        # here, not in train(): a run's config alone says what train() does, the
        # environment of a job is read by its entry point
        cfg, explicit = requeued(cfg, explicit)
        # torch_threads=auto: a multirun's jobs at once share the cores (runtime.sweep_share)
        run_id = train(cfg, explicit, share=sweep_share(HydraConfig.get()))
    except AlreadyFinished as done:  # a requeue after the job's training had ended
        print(f"{done}", file=sys.stderr)
        run_id = ", ".join(done.run_ids)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except RunFailed as err:  # e.g. diverged: the MLflow run is FAILED
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    except Terminated as err:  # SIGTERM or Ctrl-C: the MLflow run is KILLED, resumable
        print(stop_line(err), file=sys.stderr)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:  # Ctrl-C before the trainer took the signal (composing, imports)
        print("interrupted (SIGINT) before training started: nothing to resume",
              file=sys.stderr)
        sys.exit(130)
    print(f"mlflow run id: {run_id}")


def stop_line(err: Terminated) -> str:
    """One line: what stopped the run and the command that resumes it, from here."""
    resume = getattr(err, "resume", None)
    if not resume:
        return str(err)
    paths = [shown(p) for p in resume]
    arg = paths[0] if len(paths) == 1 else f"[{','.join(paths)}]"
    return (f"{err.stopped}; resume with: {shown(Path(sys.executable))} "
            f"{shown(Path(sys.argv[0]))} {shlex.quote(f'resume={arg}')}")


def shown(path: Path) -> str:
    """``path`` relative to the working directory where it is inside it, else absolute
    (unresolved: a venv's python is a link that must stay the venv's)."""
    path = Path(os.path.abspath(path))
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:  # Ctrl-C while Hydra composes or the libraries import
        print("interrupted (SIGINT) before training started: nothing to resume",
              file=sys.stderr)
        sys.exit(130)
