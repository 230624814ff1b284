"""The five paper algorithms train bit for bit as the baseline commit trains them.

The paper study's shards are trained by successive commits, so no refactoring may move a
single bit of what a run produces. This test exports the baseline commit's ``mmddpg_rl``
and ``conf`` with ``git archive``, runs ``tests/bitwise_probe.py`` (tiny runs of every
algorithm, alone and as seeds trained together, through ``train``) with that code and with
this checkout's, on this machine, and compares the fingerprints. Nothing is recorded: floats
differ between CPUs, so both sides are computed here and now.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tarfile
import io
from pathlib import Path

import pytest

from conftest import ROOT, start_script

#: The commit whose numbers the study's first shards were trained with.
BASELINE = "fa5e14b"
#: The last commit whose worst-case attacker had a DDPG trainer of its own (evaluation/attack.py),
#: which trained every published attacker; the attacker is RARL's adversary half on the
#: trainer's update since, and must train as it did.
ATTACK_BASELINE = "cf99024"


def _export(tmp_path: Path, commit: str = BASELINE) -> Path:
    try:
        ok = subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{commit}^{{commit}}"],
                            capture_output=True, timeout=30).returncode == 0
    except (OSError, subprocess.SubprocessError):
        pytest.skip("git is not available: cannot export the baseline commit")
    if not ok:
        pytest.skip(f"baseline commit {commit} is not in this clone (shallow?): "
                    "nothing to compare against")
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "mmddpg_rl", "conf"],
                             capture_output=True, check=True, timeout=60).stdout
    dest = tmp_path / f"baseline-{commit}"
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(dest, filter="data")
    return dest


def _probe(code: Path, work: Path, script: str = "bitwise_probe.py", store: Path | None = None):
    """The probe ``script`` running on the code under ``code``: this checkout's forks from
    the recipe zygote (the imports done), the baseline's is an interpreter of its own with
    that code first on its path. ``store``: a migrated empty MLflow store to start from."""
    args = [str(code / "conf"), str(work)] if script == "bitwise_probe.py" else []
    work.mkdir(parents=True, exist_ok=True)
    if store is not None:
        shutil.copyfile(store, work / "mlflow.db")
    if code == ROOT:
        return start_script(ROOT / "tests" / script, args, work, capture_stdout=True)
    env = {**os.environ, "PYTHONPATH": str(code), "RL_WARNINGS": "0"}
    return subprocess.Popen(
        [sys.executable, str(ROOT / "tests" / script), *args], env=env, cwd=work,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _lines(proc, code: Path) -> dict[str, str]:
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-4000:]
    rows = dict(line.split(" ", 1) for line in out.splitlines()
                if line and not line.startswith("\x1b") and " " in line)
    # the probe's rows are `<case> <sha256>` (and `module <path>`); a run's own start lines
    # (what it trains, its store and page) are not fingerprints
    rows = {k: v for k, v in rows.items()
            if k == "module" or (len(v) == 64 and all(c in "0123456789abcdef" for c in v))}
    assert Path(rows.pop("module")) == (code / "mmddpg_rl").resolve(), "probe ran other code"
    return rows


def test_five_algorithms_train_bitwise_as_the_baseline(tmp_path, _template_store):
    baseline = _export(tmp_path)
    procs = [(_probe(baseline, tmp_path / "old", store=_template_store), baseline),
             (_probe(ROOT, tmp_path / "new", store=_template_store), ROOT)]
    old, new = (_lines(p, code) for p, code in procs)
    assert old, "the baseline probe printed nothing"
    assert new == old


def test_the_attacker_trains_bitwise_as_its_own_ddpg_trainer_did(tmp_path):
    """The published attack tables were trained by evaluation/attack.py's own vmapped DDPG;
    the attacker now trains on RARL's adversary half through the trainer's update and the
    seed batch's stacking. Same policies, seeds and budget: the same episodes and training
    curves to the bit (Reacher on the batched kernel, Hopper's early ends on Gymnasium)."""
    baseline = _export(tmp_path, ATTACK_BASELINE)
    procs = [(_probe(baseline, tmp_path / "old", "attack_probe.py"), baseline),
             (_probe(ROOT, tmp_path / "new", "attack_probe.py"), ROOT)]
    old, new = (_lines(p, code) for p, code in procs)
    assert set(old) == {"reacher", "hopper"}, old
    assert new == old
