"""experiments/diagrams.py draws its five diagrams: run as a script, into a temporary folder."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "experiments" / "diagrams.py"
FIGURES = ("overview.png", "arm.png", "fdi_structure.png", "fdi_structure_gripper.png", "fault_zones.png")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_diagrams_script_writes_five_pngs(tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name in FIGURES:
        path = tmp_path / name
        assert path.is_file(), f"{name} not written; output:\n{proc.stdout}"
        with path.open("rb") as f:
            assert f.read(8) == PNG_SIGNATURE, f"{name} is not a PNG"
        assert path.stat().st_size > 10_000, f"{name} is only {path.stat().st_size} bytes"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(FIGURES), "no stray (temporary) files left behind"
