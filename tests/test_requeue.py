"""A requeued Slurm job resumes the run(s) it was training (mmddpg_rl.requeue).

Slurm is simulated by its environment variables (``SLURM_JOB_ID``, ``SLURM_RESTART_COUNT``,
...), the rest is real: `recipes/train.py` processes, real SIGTERM / SIGKILL, a real SQLite
store. A requeue reruns the very same command, so every attempt here does.
"""

from __future__ import annotations

import os
import re
import signal

import pytest
from mlflow.tracking import MlflowClient

from conftest import compose, only_run, run_recipe, signal_train, tiny_overrides
from mmddpg_rl.checkpoint import load_checkpoint
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.requeue import AlreadyFinished, requeued, slurm_job

TOTAL = 400  # checkpoints every 100 steps, episodes of 50 steps


@pytest.fixture(autouse=True)
def no_slurm(monkeypatch):
    """Only the Slurm variables a test sets (the suite may itself run under Slurm)."""
    for key in [k for k in os.environ if k.startswith("SLURM_")]:
        monkeypatch.delenv(key)


def _args(tmp_path, store, *extra):
    return ["algo=ddpg", *extra, *tiny_overrides(tmp_path, store, total_steps=TOTAL)]


def _checkpointed(tmp_path, seeds=1):
    return lambda: len(list((tmp_path / "ck").glob("*/step_000000200/meta.json"))) >= seeds


def _runs(store):
    client = MlflowClient(tracking_uri=store)
    return client, client.search_runs([e.experiment_id for e in client.search_experiments()])


def _stopped_step(tmp_path, run_id) -> int:
    return load_checkpoint(tmp_path / "ck" / run_id)[1]["counters"]["step"]


def _first_progress_step(stdout: str) -> int:
    return min(int(s) for s in re.findall(rf" step (\d+)/{TOTAL} ", stdout))


def _episode_steps(client, run_id):
    return sorted(m.step for m in client.get_metric_history(run_id, "train/episode_cost"))


def test_requeued_job_continues_its_killed_run(tmp_path, store, monkeypatch):
    args = _args(tmp_path, store)
    monkeypatch.setenv("SLURM_JOB_ID", "4242")
    signal_train(tmp_path, args, ready=_checkpointed(tmp_path))
    client, killed = only_run(store)
    run_id = killed.info.run_id
    assert killed.info.status == "KILLED" and killed.data.tags["slurm_job"] == "4242"
    stopped = _stopped_step(tmp_path, run_id)

    # another job's restart does not take this job's run: a new run, from step 0
    monkeypatch.setenv("SLURM_JOB_ID", "4343")
    monkeypatch.setenv("SLURM_RESTART_COUNT", "1")
    other = run_recipe("train.py", args, cwd=tmp_path, timeout=1800)
    assert "requeued Slurm job 4343 (restart 1): no KILLED or RUNNING run" in other.stderr
    assert "training anew" in other.stderr and _first_progress_step(other.stdout) == 50
    client, runs = _runs(store)
    assert {r.info.run_id: r.info.status for r in runs}[run_id] == "KILLED" and len(runs) == 2

    # this job's restart: the same run, from its checkpoint, to the end
    monkeypatch.setenv("SLURM_JOB_ID", "4242")
    again = run_recipe("train.py", args, cwd=tmp_path, timeout=1800)
    assert f"resuming run {run_id} from {tmp_path / 'ck' / run_id}" in again.stderr
    assert _first_progress_step(again.stdout) > stopped
    assert again.stdout.strip().endswith(f"mlflow run id: {run_id}")
    client, runs = _runs(store)
    assert len(runs) == 2
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED" and run.data.tags["slurm_job"] == "4242"
    assert _episode_steps(client, run_id) == list(range(50, TOTAL + 1, 50))  # none twice

    # requeued once more after it finished: nothing is trained, no duplicate run
    monkeypatch.setenv("SLURM_RESTART_COUNT", "2")
    late = run_recipe("train.py", args, cwd=tmp_path, timeout=1800)
    assert f"run {run_id} already FINISHED; nothing to train" in late.stderr
    assert late.stdout.strip().endswith(f"mlflow run id: {run_id}")
    assert len(_runs(store)[1]) == 2


def test_requeued_seeds_together_resume_together_after_sigkill(tmp_path, store, monkeypatch):
    """SIGKILL (Slurm's after its grace time) leaves the runs RUNNING: they resume from
    their last periodic checkpoint, together."""
    args = _args(tmp_path, store, "seeds=[0,1]")
    monkeypatch.setenv("SLURM_ARRAY_JOB_ID", "77")
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "3")
    monkeypatch.setenv("SLURM_JOB_ID", "80")  # an array task's own id changes nothing
    signal_train(tmp_path, args, ready=_checkpointed(tmp_path, seeds=2), sig=signal.SIGKILL)
    client, runs = _runs(store)
    ids = {r.data.tags["seed"]: r.info.run_id for r in runs}
    assert sorted(ids) == ["0", "1"] and {r.info.status for r in runs} == {"RUNNING"}
    assert {r.data.tags["slurm_job"] for r in runs} == {"77_3"}

    monkeypatch.setenv("SLURM_RESTART_COUNT", "2")
    again = run_recipe("train.py", args, cwd=tmp_path, timeout=1800)
    assert f"resuming run {ids['0']}, {ids['1']} from" in again.stderr
    assert _first_progress_step(again.stdout) > 200
    client, runs = _runs(store)
    assert sorted(r.info.run_id for r in runs) == sorted(ids.values())
    for r in runs:
        assert r.info.status == "FINISHED" and r.data.tags["seeds_trained_together"] == "0,1"
        assert _episode_steps(client, r.info.run_id) == list(range(50, TOTAL + 1, 50))


def _stopped_second_job(tmp_path) -> bool:
    """Two sweep jobs have checkpoints, the second (not finished) at step 200 or later."""
    roots = [d for d in (tmp_path / "ck").glob("*") if d.is_dir()]
    return len(roots) == 2 and any(
        (d / "step_000000200" / "meta.json").exists()
        and not (d / f"step_{TOTAL:09d}").exists() for d in roots)


def test_a_requeued_multirun_resumes_each_job_its_own_run(tmp_path, store, monkeypatch):
    """A Hydra multirun inside one Slurm job, whose jobs share env, algo and seed (they
    differ in tau): the requeued attempt matches each job's runs by its number in the sweep
    (tag ``sweep_job``; the sweep's own directory is new), so the finished job trains
    nothing and the stopped one resumes its own run, not the newest of the Slurm job."""
    args = ["-m", "algo.tau=0.005,0.01", *_args(tmp_path, store)]
    monkeypatch.setenv("SLURM_JOB_ID", "6060")
    signal_train(tmp_path, args, ready=lambda: _stopped_second_job(tmp_path))
    client, runs = _runs(store)
    jobs = {r.data.tags["sweep_job"]: r for r in runs if "sweep_job" in r.data.tags}
    assert sorted(jobs) == ["0", "1"]
    assert [jobs[j].info.status for j in "01"] == ["FINISHED", "KILLED"]
    assert [jobs[j].data.params["algo.tau"] for j in "01"] == ["0.005", "0.01"]
    first, second = (jobs[j].info.run_id for j in "01")

    monkeypatch.setenv("SLURM_RESTART_COUNT", "1")
    again = run_recipe("train.py", args, cwd=tmp_path, timeout=1800)
    assert f"run {first} already FINISHED; nothing to train" in again.stderr
    assert f"resuming run {second} from {tmp_path / 'ck' / second}" in again.stderr
    client, runs = _runs(store)
    trained = [r for r in runs if "sweep_job" in r.data.tags]
    assert sorted(r.info.run_id for r in trained) == sorted([first, second])  # no new run
    assert client.get_run(second).info.status == "FINISHED"
    assert _episode_steps(client, second) == list(range(50, TOTAL + 1, 50))


# ------------------------------------------------------------------ without training
def test_job_identity():
    assert slurm_job({}) is None
    assert slurm_job({"SLURM_JOB_ID": "12"}) == "12"
    assert slurm_job({"SLURM_JOB_ID": "12", "SLURM_ARRAY_JOB_ID": "10",
                      "SLURM_ARRAY_TASK_ID": "2", "SLURM_CLUSTER_NAME": "c"}) == "c/10_2"


def test_explicit_resume_and_first_attempts_look_nothing_up(tmp_path, capsys):
    # an unreachable store: a lookup would fail
    cfg = compose(tiny_overrides(tmp_path, "http://127.0.0.1:9"))
    out, explicit = requeued(cfg, ["seed"], {"SLURM_JOB_ID": "5"})
    assert out.resume is None and explicit == ["seed"] and out.mlflow.tags.slurm_job == "5"
    cfg.resume = str(tmp_path)
    out, _ = requeued(cfg, ["resume"], {"SLURM_JOB_ID": "5", "SLURM_RESTART_COUNT": "1"})
    assert out.resume == str(tmp_path) and capsys.readouterr().err == ""
    with pytest.raises(ConfigError, match=r"^SLURM_RESTART_COUNT='x' is not allowed"):
        requeued(cfg, [], {"SLURM_JOB_ID": "5", "SLURM_RESTART_COUNT": "x"})


def test_a_requeue_after_the_runs_finished_trains_nothing(tmp_path, store):
    """Slurm may requeue a job after its training ended (while it evaluated or exited): the
    job's newest run of every seed FINISHED means nothing is left to train, not a duplicate;
    one seed unfinished means the usual lookup."""
    cfg = compose(tiny_overrides(tmp_path, store) + ["algo=ddpg", "seeds=[0,1]"])
    client = MlflowClient(tracking_uri=store)
    exp = client.create_experiment(cfg.mlflow.experiment)

    def run(seed, status):
        r = client.create_run(exp, tags={"slurm_job": "9", "env": cfg.env.name,
                                         "algo": cfg.algo.name, "seed": str(seed)})
        client.set_terminated(r.info.run_id, status)
        return r.info.run_id

    environ = {"SLURM_JOB_ID": "9", "SLURM_RESTART_COUNT": "1"}
    run(0, "KILLED")  # older attempts do not count: the newest run of each seed does
    done = [run(0, "FINISHED"), run(1, "FINISHED")]
    with pytest.raises(AlreadyFinished, match=r"^requeued Slurm job 9 \(restart 1\): run "
                       rf"{done[0]}, {done[1]} already FINISHED; nothing to train$") as err:
        requeued(cfg, ["seeds"], environ)
    assert err.value.run_ids == done

    run(1, "FAILED")  # seed 1's newest did not finish: train (no checkpoint to resume)
    out, _ = requeued(cfg, ["seeds"], environ)
    assert out.resume is None and list(out.seeds) == [0, 1]


SUBMITIT_LIKE = '''"""recipes/train.py under a preemption handler like submitit's: on SIGUSR2 it requeues the
job (here: writes a marker) and exits at once (submitit: sys.exit(-1))."""
import runpy, signal, sys
TRAIN = {train!r}

def requeue(signum, frame):
    open("requeued", "w").write("by the handler")
    sys.exit(-1)

signal.signal(signal.SIGUSR2, requeue)
sys.argv = [TRAIN, *sys.argv[1:]]
runpy.run_path(TRAIN, run_name="__main__")
'''


def test_preemption_signal_checkpoints_then_reaches_the_launchers_handler(tmp_path, store,
                                                                          monkeypatch):
    """Slurm warns with SIGUSR2 and the submitit launcher's handler requeues the job and
    exits at once: the trainer takes the signal first (checkpoint at the episode boundary,
    run KILLED), then hands it on; the requeued attempt continues from that checkpoint."""
    from conftest import ROOT

    script = tmp_path / "submitit_like.py"
    script.write_text(SUBMITIT_LIKE.format(train=str(ROOT / "recipes" / "train.py")))
    args = _args(tmp_path, store)
    monkeypatch.setenv("SLURM_JOB_ID", "5151")
    stderr = signal_train(tmp_path, args, ready=_checkpointed(tmp_path), sig=signal.SIGUSR2,
                          script=script, returncode=255)
    assert (tmp_path / "requeued").read_text() == "by the handler"
    assert re.search(r"stopped by SIGUSR2 at env step \d+; resume with resume=.*; SIGUSR2 "
                     r"handed on to the handler it interrupted", stderr), stderr[-2000:]
    client, run = only_run(store)
    assert run.info.status == "KILLED"
    stopped = _stopped_step(tmp_path, run.info.run_id)
    assert stopped >= 200 and stopped % 50 == 0  # an episode boundary

    monkeypatch.setenv("SLURM_RESTART_COUNT", "1")
    again = run_recipe("train.py", args, cwd=tmp_path, timeout=1800)
    assert f"resuming run {run.info.run_id}" in again.stderr
    assert _first_progress_step(again.stdout) > stopped
    run = client.get_run(run.info.run_id)
    assert run.info.status == "FINISHED"
    assert _episode_steps(client, run.info.run_id) == list(range(50, TOTAL + 1, 50))
