"""The repository reads as ``STYLE.md`` asks, by ruff's rules in ``pyproject.toml`` (pycodestyle,
pyflakes, import order, bugbear; lines of 100) and as ``ruff format`` writes it: the package, the
tests, the benchmarks, the notebooks and the docs' code blocks. ruff is pinned in the ``test``
extra, so a new release cannot add findings here."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _ruff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ruff", *args, "--no-cache", "."],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_ruff_finds_nothing():
    proc = _ruff("check", "--output-format", "concise")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "All checks passed" in proc.stdout, proc.stdout


def test_ruff_format_changes_nothing():
    proc = _ruff("format", "--check")
    assert proc.returncode == 0, proc.stdout + proc.stderr
