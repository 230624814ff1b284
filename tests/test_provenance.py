"""Which code produced a result: the files a dirty checkout had not committed are recorded
beside ``dirty: true`` (a result started beside other work says *which* files differed)."""

from __future__ import annotations

import subprocess

from mmddpg_rl.bundle import _Commit
from mmddpg_rl.provenance import checkout_state


def _git(root, *args):
    subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True)


def git_changes(root) -> list[str]:
    return list(checkout_state(root)[1])


def test_git_changes_lists_the_tracked_files_that_differ(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    for name in ("a.md", "b c.txt", "old.py", "kept.py"):
        (repo / name).write_text("x\n")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first")
    assert git_changes(repo) == []
    (repo / "a.md").write_text("changed\n")  # modified, not staged
    (repo / "b c.txt").write_text("staged\n")  # a name with a space, staged
    _git(repo, "add", "b c.txt")
    _git(repo, "mv", "old.py", "new.py")  # a rename lists the new name once
    (repo / "untracked.log").write_text("not tracked\n")  # untracked: never listed
    assert git_changes(repo) == ["a.md", "b c.txt", "new.py"]
    assert git_changes(tmp_path / "not-a-repo") == []


def test_a_bundle_stamp_names_the_changed_files_only_when_dirty():
    clean = _Commit("abc").stamp(kind="attack")
    assert clean["dirty"] is False and "changed" not in clean and clean["kind"] == "attack"
    dirty = _Commit("abc", ("results/x/README.md",)).stamp()
    assert dirty["dirty"] is True and dirty["changed"] == ["results/x/README.md"]
