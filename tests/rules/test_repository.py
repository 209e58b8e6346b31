"""The repository's own rules: git ignores the default outputs, no unused pytest markers, the GPU
installation is documented with its extra."""

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_git_ignores_the_default_outputs():
    listed = ["jaxfdi_demo/x", "sweep_results/x", "jaxfdi_tuned.json", "zones.png", "jaxfdi_sensitivity/x"]
    proc = subprocess.run(["git", "check-ignore", *listed], cwd=ROOT, capture_output=True, text=True)
    if proc.returncode == 128:
        pytest.skip("not a git checkout")
    assert sorted(proc.stdout.split()) == sorted(listed)


def test_no_unused_pytest_markers():
    text = (ROOT / "pyproject.toml").read_text()
    assert "slow" not in text  # the marker was never used: removed, not kept as a trap


def test_gpu_installation_is_documented_with_an_extra():
    import tomllib

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert any(d.startswith("jax[cuda") for d in extras["cuda"])
    readme = (ROOT / "README.md").read_text()
    assert "pip install -e '.[cuda]'" in readme and "has not been run on a GPU" in readme
