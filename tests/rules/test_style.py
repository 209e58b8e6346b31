"""ruff (lint and format, one line length: pyproject.toml) passes on the whole project."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TREES = ["src", "tests", "benchmarks", "experiments", "docs"]


def ruff(*args) -> subprocess.CompletedProcess:
    exe = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    if not Path(exe).exists():
        pytest.fail("ruff is not installed: pip install -e '.[test]'")
    return subprocess.run([exe, *args], cwd=ROOT, capture_output=True, text=True)


def test_ruff_lint_passes():
    proc = ruff("check", *TREES)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ruff_format_is_applied():
    proc = ruff("format", "--check", *TREES)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ruff_catches_a_planted_violation(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\n\ndef f():\n    import sys\n    return sys\n")
    proc = ruff("check", "--config", str(ROOT / "pyproject.toml"), str(bad))
    assert proc.returncode != 0 and "F401" in proc.stdout and "PLC0415" in proc.stdout, proc.stdout
