"""Every schema of :mod:`mmddpg_rl.config` into Hydra's ConfigStore: one call.

Each recipe calls :func:`register_configs` once before ``@hydra.main``. The algorithm
schemas come from the registry (:mod:`mmddpg_rl.algorithms`: adding an algorithm is one
module there, one YAML under ``conf/algo`` and one registry line).
"""

from __future__ import annotations

from dataclasses import replace

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from . import config as c
from .algorithms import REGISTRY, paper_algorithms

#: ``conf/<name>.yaml`` extends ``<name>_schema`` (``defaults: [<name>_schema, _self_]``)
SCHEMAS = {
    "train": c.TrainConfig,
    "evaluate": c.EvaluateConfig,
    "study": c.StudyConfig,
    "ablation": c.AblationConfig,
    "attack_scan": c.AttackScanConfig,
    "calibration": c.CalibrationConfig,
    "sb3_reference": c.SB3ReferenceConfig,
    "report": c.ReportConfig,
    "claims": c.ClaimsConfig,
    "bundle": c.BundleConfig,
    "watch": c.WatchConfig,
}


def register_configs() -> None:
    """Store every schema (idempotent), and the ``study_label`` resolver of
    ``conf/report.yaml`` (``${study_label:${study}}``: the study name, ``all`` for null)."""
    cs = ConfigStore.instance()
    # the study's default algorithms are the registry's paper ones, known only above it
    nodes = {**SCHEMAS, "study": replace(c.StudyConfig(), algos=paper_algorithms())}
    for name, node in nodes.items():
        cs.store(name=f"{name}_schema", node=node)
    # The group schemas live outside the groups (the group YAMLs extend them through
    # `/env_schema@_here_`, `/<algo>_schema@_here_`), so `env=` and `algo=` offer only the
    # YAML configs, never a schema.
    cs.store(name="env_schema", node=c.EnvConfig)
    for name, algo in REGISTRY.items():
        cs.store(name=f"{name}_schema", node=algo.config)
    OmegaConf.register_new_resolver("study_label", lambda s: "all" if s is None else str(s),
                                    replace=True)


__all__ = ["SCHEMAS", "register_configs"]
