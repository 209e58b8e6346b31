"""``jaxfdi.cli.main`` (and ``python -m jaxfdi.cli``): suggestions for misspelled options, readable
help, the compilation cache."""

import subprocess
import sys
from pathlib import Path

import pytest

from jaxfdi.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_a_misspelled_option_suggests_the_right_one(capsys):
    with pytest.raises(SystemExit) as info:
        main(["demo", "--senarios", "10"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "--senarios (did you mean --scenarios?)" in err and "usage: jaxfdi demo" in err
    with pytest.raises(SystemExit):
        main(["sweep", "x.toml", "--merge-onyl"])
    assert "did you mean --merge-only?" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["reach", "--target", "1", "1", "--zzzz"])
    err = capsys.readouterr().err
    assert "unrecognized arguments: --zzzz" in err and "did you mean" not in err  # nothing close


def test_sweep_help_shows_percent_once():
    text = subprocess.run([sys.executable, "-m", "jaxfdi.cli", "sweep", "--help"], capture_output=True, text=True, check=True).stdout
    assert "i % N" in text and "%%" not in text


def test_the_compilation_cache_follows_jaxfdi_cache_and_is_documented(tmp_path):
    code = "import os, jax; from jaxfdi.cli.main import enable_compilation_cache; enable_compilation_cache(); print(jax.config.jax_compilation_cache_dir)"
    env = dict(__import__("os").environ, JAXFDI_CACHE=str(tmp_path / "cache"), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout.strip()
    assert out == str(tmp_path / "cache") and (tmp_path / "cache").is_dir()
    readme = (ROOT / "README.md").read_text()
    assert "JAXFDI_CACHE" in readme and "~/.cache/jaxfdi/xla" in readme and "rm -rf ~/.cache/jaxfdi/xla" in readme
