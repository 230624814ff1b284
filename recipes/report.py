"""The study report: `python recipes/report.py study=<name>` (from the MLflow store) or
`python recipes/report.py bundle=results/<name>` (from a results bundle).

Finds the study's finished, evaluated training runs, and writes results.md, results.csv and
the figures (PNG + SVG) into `output_dir` (default: Hydra's job directory; for a bundle, the
bundle directory); from the store with `log_to_mlflow=true` also under `report/` of the run
tagged `study_report=<name>`.
"""

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from mmddpg_rl.bundle import load_bundle
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.config_store import register_configs
from mmddpg_rl.report import load_study, log_report, write_report

register_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="report")
def main(cfg: DictConfig) -> None:
    try:
        if cfg.bundle:
            study = load_bundle(cfg.bundle)
            if cfg.study is not None and cfg.study != study.name:
                raise ConfigError(f"study={cfg.study!r} is not allowed: the bundle "
                                  f"{cfg.bundle} holds study {study.name!r}")
            out_dir = cfg.output_dir or cfg.bundle
        else:
            study = load_study(cfg.mlflow.tracking_uri, experiment=cfg.mlflow.experiment,
                               study=cfg.study, cache_dir=cfg.cache_dir)
            out_dir = cfg.output_dir or HydraConfig.get().runtime.output_dir
        files = write_report(study, out_dir, reps=cfg.bootstrap_reps, seed=cfg.bootstrap_seed,
                             confidence=cfg.confidence, curve_points=cfg.curve_points)
        run_id = None
        if cfg.log_to_mlflow and not cfg.bundle:
            run_id = log_report(files, tracking_uri=study.tracking_uri,
                                experiment=cfg.mlflow.experiment, name=study.label)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    runs = ", ".join(f"{env}: {n}" for env, n in study.runs.groupby("env").size().items())
    print(f"study {study.label}: {len(study.runs)} runs ({runs})")
    for note in study.notes:
        print(f"note: {note}")
    print(f"report in {files[0]} ({len(files)} files in {out_dir})")
    if run_id:
        print(f"logged to run {run_id} (tag study_report={study.label})")


if __name__ == "__main__":
    main()
