"""Every ``SPEC §N`` cited in the repository resolves to a section of docs/spec.md (the
project's spec; issue 33: the citations once pointed at a file outside the repository)."""

from __future__ import annotations

import re
import subprocess

from conftest import ROOT

# "SPEC §3", "SPEC.md §3", and "SPEC \u00a73" as JSON files escape it
CITATION = re.compile(r"SPEC(?:\.md)?\s*(?:§|\\u00a7)\s*(\d+)")
SECTION = re.compile(r"^## (\d+)\. ", re.M)


def _repo_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [f for f in out.splitlines() if (ROOT / f).is_file()]


def citations() -> dict[int, list[str]]:
    found: dict[int, list[str]] = {}
    for rel in _repo_files():
        try:
            text = (ROOT / rel).read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):  # binary files: figures, parquet
            continue
        for m in CITATION.finditer(text):
            found.setdefault(int(m.group(1)), []).append(rel)
    return found


def test_every_spec_citation_is_a_section_of_docs_spec():
    sections = {int(n) for n in SECTION.findall((ROOT / "docs" / "spec.md").read_text())}
    cited = citations()
    # the code cites the spec throughout: finding none means the pattern broke, not the code
    assert {1, 2, 3, 4, 6} <= set(cited), sorted(cited)
    missing = {n: sorted(set(files))[:5] for n, files in cited.items() if n not in sections}
    assert not missing, f"SPEC sections cited but not in docs/spec.md: {missing}"
    assert sections == set(range(1, max(sections) + 1)), sorted(sections)  # numbered in order


def test_the_spec_says_what_spec_citations_mean():
    head = (ROOT / "docs" / "spec.md").read_text()[:600]
    assert "SPEC §N" in head and "tests/test_spec_citations.py" in head
