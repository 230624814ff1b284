"""The Hydra schema of ``conf/report.yaml`` (``recipes/report.py``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from .common import DEFAULT_EXPERIMENT


@dataclass
class ReportMlflowConfig:
    # None: $MLFLOW_TRACKING_URI if set, else sqlite:///<project>/mlflow.db
    tracking_uri: Optional[str] = None
    experiment: str = DEFAULT_EXPERIMENT


@dataclass
class ReportConfig:
    study: Optional[str] = None  # the runs' `study` tag; None: every evaluated run
    output_dir: Optional[str] = None  # None: Hydra's job directory
    bootstrap_reps: int = 2000
    bootstrap_seed: int = 0
    confidence: float = 0.95
    curve_points: int = 100  # bins of the learning curves' step grid
    cache_dir: Optional[str] = None  # None: a per-store folder in this user's cache dir
    # a results bundle (mmddpg_rl.bundle) to read instead of the store; the report then goes
    # into the bundle directory unless output_dir says otherwise, and is not logged
    bundle: Optional[str] = None
    log_to_mlflow: bool = True  # log the files under report/ of a run tagged study_report=<name>
    mlflow: ReportMlflowConfig = field(default_factory=ReportMlflowConfig)


def register_report_config() -> None:
    """The ``report_schema`` node of ``conf/report.yaml``, and its ``study_label`` resolver
    (``${study_label:${study}}``: the study name, ``all`` for null)."""
    ConfigStore.instance().store(name="report_schema", node=ReportConfig)
    OmegaConf.register_new_resolver("study_label", lambda s: "all" if s is None else str(s),
                                    replace=True)
