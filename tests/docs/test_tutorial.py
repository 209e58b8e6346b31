"""docs/tutorial.py runs end to end."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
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
