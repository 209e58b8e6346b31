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


def test_the_command_line_starts_without_importing_matplotlib_or_scipy_signal():
    # half a second and most of a second of every command's start (and of every error message):
    # they are imported by the drawing and the smoothing functions, not by the modules
    code = "import sys, jaxfdi.cli; print([m for m in ('matplotlib', 'scipy.signal') if m in sys.modules])"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"


def test_in_process_commands_leave_the_cache_off_in_the_test_workers(capsys):
    # the command switches XLA's persistent cache on for its process; in the suite's workers
    # that would read programs other processes (other devices and flags) wrote: conftest turns
    # the call off, and this checks that the switch really is off
    import jax

    from jaxfdi.cli import main

    assert main(["demo", "--scenarios", "0"]) == 2  # a refused value, after the cache call
    assert "error:" in capsys.readouterr().err
    assert not jax.config.jax_compilation_cache_dir
