"""The tutorial runs end to end, and the API reference builds from the docstrings with
warnings as errors (one page per package), so neither can rot."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="")


def test_the_tutorial_runs_every_step(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "tutorial.py"), "--out", str(tmp_path / "t")], capture_output=True, text=True, env=ENV, timeout=400
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for step in ("1-2. simulate a batch:", "3. residuals of one case:", "4. tune the gains:", "5. sweep the onset:", "6. supervise the faulty runs:", "done;"):
        assert step in proc.stdout, (step, proc.stdout[-2000:])
    for f in ("residuals.png", "tuned.json", "sweep/cells.csv", "sweep/results.npz"):
        assert (tmp_path / "t" / f).exists(), f


def test_the_api_reference_builds_without_warnings(tmp_path):
    proc = subprocess.run([sys.executable, "-W", "error", "-m", "pdoc", "jaxfdi", "-o", str(tmp_path)], capture_output=True, text=True, env=ENV, timeout=300)
    assert proc.returncode == 0 and "Warn" not in proc.stderr, proc.stderr[-3000:]
    for page in ("jaxfdi.html", *(f"jaxfdi/{p}.html" for p in ("core", "kinematics", "sim", "tuning", "sweep", "viz", "cli"))):
        assert (tmp_path / page).stat().st_size > 2000, page
    top = (tmp_path / "jaxfdi.html").read_text()
    for name in ("simulate", "sample_scenarios", "nearest_reachable", "tune", "load_sweep"):
        assert name in top, name
