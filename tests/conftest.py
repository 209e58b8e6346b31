"""Tests run on CPU in float64 (numerical checks against closed forms and numpy references)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

import jaxfdi  # noqa: E402

# one CPU device with jaxfdi's single-threaded kernels, as a script that calls it gets
jaxfdi.configure_cpu(1)
jax.config.update("jax_enable_x64", True)
# implicit rank promotion hides shape bugs (a (J,) vector meeting a (B, J) batch): an error here
jax.config.update("jax_numpy_rank_promotion", "raise")

# The command line keeps compiled programs in XLA's persistent cache; called in-process here it
# would switch that cache on for every later test of the worker, which then reads executables
# that other processes (other device layouts and flags: the CLI and docs subprocesses) wrote:
# a warm cache aborted a worker in XLA's deserialisation. The subprocess tests keep the cache.
# (``jaxfdi.cli.main`` is the command's function, re-exported by ``jaxfdi.cli``; the module is
# patched through ``sys.modules``: an attribute set on the function would change nothing)
import sys  # noqa: E402

import pytest  # noqa: E402

import jaxfdi.cli  # noqa: E402, F401

sys.modules["jaxfdi.cli.main"].enable_compilation_cache = lambda *args, **kwargs: None


# A test worker killed by a native abort is replaced by pytest-xdist, which puts the unfinished
# tests of its file back in the queue (loadfile scheduling): the crashed test runs again on the
# new worker. XLA's CPU compiler in jaxlib 0.10.2 aborted a worker about once in six full runs,
# in a different test each time (tests that pass alone and on every other run); so the first
# crash of a test is reported as a rerun, not a failure, and named in the summary. A test that
# crashes twice fails.
CRASHED: list[str] = []


@pytest.hookimpl(optionalhook=True)
def pytest_handlecrashitem(crashitem, report, sched):
    if crashitem in CRASHED:
        return None
    CRASHED.append(crashitem)
    report.outcome = "rerun"
    report.longrepr = f"{report.longrepr}; it runs once more on the replacement worker (a second crash fails)"
    return True


def pytest_report_teststatus(report):
    if report.outcome == "rerun":
        return "rerun", "R", ("RERUN", {"yellow": True})
    return None


def pytest_terminal_summary(terminalreporter):
    for nodeid in CRASHED:
        terminalreporter.write_line(f"worker crashed in {nodeid}: run again (see tests/conftest.py)", yellow=True)


# Scheduling over the two workers (``--dist loadgroup --no-loadscope-reorder`` in pyproject.toml).
# Each test file is one unit of work, so its tests share the compiled programs of its worker, but
# the documentation test is one unit per document (its blocks share a work folder only within a
# document). Units are handed out in collection order, so the heaviest go first: xdist's own
# reordering put the files with few tests last, which are the end-to-end scripts of a minute or
# two each, where whichever starts last sets the end of the run. The weights are the
# units' seconds in one full run of the suite on the 2-core machine (docs/performance.md); a unit
# not listed counts as light and keeps its place.
WEIGHTS = {
    "tests/integration/test_generators.py": 358,
    "docs/residuals.md": 174,
    "tests/kinematics/test_reach.py": 152,
    "tests/integration/test_coupled_tuning.py": 147,
    "tests/integration/test_reliability.py": 112,
    "tests/kinematics/test_arm3.py": 80,
    "tests/integration/test_residual_comparison.py": 76,
    "docs/kinematics.md": 75,
    "tests/sim/test_supervisor.py": 72,
    "docs/recordings.md": 69,
    "tests/cli/test_demo.py": 66,
    "tests/tuning/test_surrogate.py": 63,
    "tests/core/test_diagnosis.py": 58,
    "tests/sim/test_segments.py": 53,
    "docs/tuning.md": 49,
    "tests/sweep/test_runner.py": 48,
    "README.md": 47,
    "docs/section5.md": 45,
}


def work_unit(item) -> str:
    """The unit ``item`` runs in: its file, or for a documentation block its document."""
    block = getattr(item, "callspec", None) and item.callspec.params.get("block")
    return block.doc if item.nodeid.startswith("tests/docs/test_readme.py::") and block is not None else item.nodeid.split("::")[0]


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    for item in items:
        item.add_marker(pytest.mark.xdist_group(work_unit(item)))
    order = {unit: i for i, unit in enumerate(dict.fromkeys(work_unit(item) for item in items))}
    items.sort(key=lambda item: (-WEIGHTS.get(work_unit(item), 0), order[work_unit(item)]))
