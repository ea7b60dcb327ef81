"""The repository speaks of the project only: what it is, how to use it, what it measured. How the work went
(its dated steps, the tasks it answered, branch names, commit hashes) lives in git history, not in its files."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# the words spelled in pieces, so that this file is not itself a hit
HISTORY = re.compile(r"\b(" + "|".join(["sess" + "ions?", "iss" + "ues?", "must" + r"[- ]shows?"]) + r")\b", re.I)
# uses of the words that are about the project itself
ALLOWED = [
    re.compile(r"scope\s*=\s*[\"']" + "sess" + r"ion[\"']"),  # pytest's fixtures scoped to the whole run
    re.compile(r"requests?\." + "Sess" + "ion"),  # an HTTP client object
    re.compile("Python " + "sess" + "ion", re.I),  # an interactive interpreter
]
VENDORED = {"src/sceneadapt/export/assets/three.module.min.js"}  # three.js, as released
HASH = re.compile(r"\b(commit|branch)\b[^\n]{0,20}\b[0-9a-f]{7,40}\b", re.I)


def _tracked_text_files() -> list[Path]:
    names = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    out = []
    for name in names:
        p = ROOT / name
        if name in VENDORED or not p.is_file():
            continue
        data = p.read_bytes()
        if b"\0" in data[:4096]:
            continue  # binary
        out.append(p)
    return out


def _hits(text: str) -> list[str]:
    bad = []
    for line in text.splitlines():
        if HISTORY.search(line) and not any(a.search(line) for a in ALLOWED):
            bad.append(line.strip()[:160])
        elif HASH.search(line):
            bad.append(line.strip()[:160])
    return bad


def test_no_history_words_in_the_repository():
    found = {str(p.relative_to(ROOT)): h for p in _tracked_text_files() if (h := _hits(p.read_text(errors="replace")))}
    assert not found, "\n".join(f"{k}: {v[:3]}" for k, v in sorted(found.items()))


def test_the_check_sees_history_and_spares_fixtures():
    assert _hits("Measured in " + "sess" + "ion 12.")
    assert _hits("as the " + "iss" + "ue asks")
    assert _hits("the " + "must" + "-show holds")
    assert _hits("see " + "commit " + "557d" + "3f2")
    assert not _hits('@pytest.fixture(scope="' + "sess" + 'ion")')
    assert not _hits("the leading foot; an unbroken chain")
    assert not _hits("run() in a Python " + "sess" + "ion")
