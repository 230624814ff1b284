"""The names of the tags a study puts on its runs, and what they say: one home below the
study (which sets them), the bundle (which exports, checks and rewrites them), the replay and
the report's cache (which read them).

- ``study=<name>`` on every run of a study, and ``study_parent=true`` on the one run that
  parents them (``study_parent``);
- ``eval_attack`` (``ATTACK_TAG``): the settings a run was attacked at and a fingerprint of
  its attack results (``attack_tag``), so that attacking it again by hand at other settings
  makes the tag stale instead of wrong (``attack_current``);
- ``attacked_together`` (``ATTACKED_TOGETHER_TAG``): the seeds attacked as one batch.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping

from mlflow.tracking import MlflowClient

from .errors import ConfigError, bad_value
from .evaluation.attack import default_bounds
from .run_evaluation import attack_settings
from .tracking import retry

#: the run tag that says at which settings a run was attacked, and with which results
ATTACK_TAG = "eval_attack"
#: The seeds of an (env, algo) whose policies were attacked as one batch (an attack
#: instance's randomness depends on its batch, as a seed's training does on its batch mates).
ATTACKED_TOGETHER_TAG = "attacked_together"


def attack_metrics(metrics: Mapping) -> dict[str, float]:
    """The ``eval/attack/...`` entries of a run's metrics (they change when it is attacked
    again)."""
    return {k: float(v) for k, v in sorted(metrics.items()) if k.startswith("eval/attack/")}


def attack_stamp(metrics: Mapping) -> str:
    """A short fingerprint of a run's attack results (``attack_metrics``), ``none`` without
    any: what a study's ``eval_attack`` tag and the report's cache tie the files to."""
    found = attack_metrics(metrics)
    if not found:
        return "none"
    return hashlib.sha1(json.dumps(found, sort_keys=True).encode()).hexdigest()[:12]


def attack_tag(attack: Mapping, env: str, metrics: Mapping) -> str:
    """The ``eval_attack`` tag of a run attacked at ``attack`` (an ``attack`` node) whose
    metrics are ``metrics``: every setting, the task's default bounds written out (so a
    change of the defaults is a change of settings), and a fingerprint of the run's
    ``eval/attack/...`` results."""
    bounds, s = attack_settings(attack, 0)
    bounds = bounds or default_bounds(env)
    return (f"bounds={','.join(f'{b:g}' for b in bounds)} steps={s.steps} "
            f"learning_starts={s.learning_starts} batch_size={s.batch_size} "
            f"hidden={','.join(map(str, s.hidden))} "
            f"attacker_seeds={','.join(map(str, s.attacker_seeds))} episodes={s.episodes}; "
            f"results {attack_stamp(metrics)}")


def attack_node(tag: str) -> dict:
    """The ``attack`` node a run's ``eval_attack`` tag (``attack_tag``) was written from:
    its bounds and settings, for an action that attacks the run again at its own settings
    (more attacker seeds in the bundle). A tag that is not ``attack_tag``'s is refused."""
    settings = (tag or "").rsplit("; results ", 1)[0]
    node: dict = {}
    try:
        for item in settings.split():
            key, value = item.split("=", 1)
            if key in ("bounds", "hidden", "attacker_seeds"):
                node[key] = [(float if key == "bounds" else int)(v) for v in value.split(",")]
            else:
                node[key] = int(value)
        attack_settings(node, 0)
    except (ValueError, ConfigError):
        node = {}
    if set(node) != {"bounds", "steps", "learning_starts", "batch_size", "hidden",
                     "attacker_seeds", "episodes"}:
        raise bad_value(ATTACK_TAG, tag, "a tag attack_tag wrote: 'bounds=... steps=... "
                        "learning_starts=... batch_size=... hidden=... attacker_seeds=... "
                        "episodes=...; results <stamp>'")
    return node


def attack_current(tags: Mapping, metrics: Mapping, attack: Mapping, env: str) -> bool:
    """The run was attacked at these settings, and its attack results are those tagged."""
    done = set((tags.get("eval_protocols") or "").split(","))
    return ("attack" in done and attack_stamp(metrics) != "none"
            and tags.get(ATTACK_TAG) == attack_tag(attack, env, metrics))


def bundled_attack_metrics(run: Mapping) -> dict:
    """A bundled run's ``eval/attack/...`` results, as its ``run.json`` holds them."""
    return dict((run.get("eval_summary") or {}).get("attack") or {})


def study_parent(client: MlflowClient, exp_id: str, name: str) -> str:
    """The run that parents study ``name``'s runs in experiment ``exp_id`` (created once)."""
    found = client.search_runs([exp_id], f"tags.study = '{name}' and tags.study_parent = 'true'")
    if found:
        return found[0].info.run_id
    return retry(client.create_run, exp_id, run_name=f"study {name}",
                 tags={"study": name, "study_parent": "true"}).info.run_id


__all__ = ["ATTACKED_TOGETHER_TAG", "ATTACK_TAG", "attack_current", "attack_metrics", "attack_node",
           "attack_stamp", "attack_tag", "bundled_attack_metrics", "study_parent"]
