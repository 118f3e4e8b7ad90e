"""The project speaks of itself only: no file mentions how it was developed.

How and when things were built belongs in git history and in the tracker; the files a user reads
say what the software is and does now (the MC-PILCO software guide is cited by its authors and
title). This file, which states the rule, is the one file not scanned.
"""

import pathlib
import re
import shutil
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

# written in pieces so that this file does not match itself
PATTERNS = [r"\bthe " + "guide\\b", r"\bissue " + r"#?\d+", r"\bwork " + "period", r"\bwork " + "item",
            r"\bsess" + r"ion\b"]
TEXT = {".py", ".md", ".toml", ".txt", ".ipynb", ".cfg", ".yml", ".yaml", ".json", ".xml", ""}


def _tracked() -> list[pathlib.Path]:
    git = shutil.which("git")
    if git is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    out = subprocess.run([git, "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    me = pathlib.Path(__file__).resolve()
    return [ROOT / p for p in out.splitlines() if pathlib.Path(p).suffix in TEXT and (ROOT / p).resolve() != me]


def test_no_file_speaks_of_how_the_project_was_developed():
    rx = re.compile("|".join(PATTERNS), re.IGNORECASE)
    hits = []
    for f in _tracked():
        if not f.is_file() or f.stat().st_size > 2_000_000:
            continue
        try:
            text = f.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if rx.search(line):
                hits.append(f"{f.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not hits, "process words in project files:\n" + "\n".join(hits[:30])
