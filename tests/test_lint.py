"""`ruff check` (configured in pyproject.toml) passes on the whole tree: the suite is the CI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_check_passes():
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "--output-format", "concise", "src", "tests",
                          "benchmarks", "scripts"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert "No module named ruff" not in res.stderr, "ruff is a dev dependency: pip install -e '.[dev]'"
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]


def test_no_reference_outside_the_repository():
    """What the code cites lives in docs/ (the repository explains itself)."""
    # the names are spelled in pieces so that this file is not itself a hit
    outside = ["reference" + "-facts", "shared" + "/docs", "design" + r"\.md", "style" + r"\.md"]
    res = subprocess.run(["grep", "-rnE", "|".join(outside), "src", "tests"], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 1 and not res.stdout, res.stdout[:3000]
