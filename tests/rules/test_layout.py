"""The tests mirror the package (docs/architecture.md, "Tests"): every module
``src/jaxfdi/<package>/<name>.py`` has its test file ``tests/<package>/test_<name>.py`` and every
top-level module ``src/jaxfdi/<name>.py`` has ``tests/test_<name>.py`` (a leading underscore
dropped: ``_validation.py`` -> ``test_validation.py``), unless an exemption below names the file
that tests it. Every test file of a package folder, and every test file at the top, names an
existing module; the other folders are the cross-cutting ones (``docs``, ``rules``,
``integration``). Each rule has a negative case: the checker must find a planted violation.
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "src" / "jaxfdi"
TESTS = ROOT / "tests"

# folders of tests that belong to no module: documentation, house rules, features together
CROSS_CUTTING = {"docs", "rules", "integration"}

# module (relative to src/jaxfdi) -> the test file that tests it, for a module that has no test
# file of its own name
EXEMPT = {
    # `python -m jaxfdi.cli`: three lines that call cli.main; run as a user runs it there
    "cli/__main__.py": "tests/cli/test_main.py",
}


def expected_test(module: Path) -> Path:
    """``tests/<package>/test_<name>.py`` of ``module`` (a path relative to src/jaxfdi)."""
    return Path("tests") / module.parent / f"test_{module.stem.lstrip('_')}.py"


def layout_problems(modules: set[Path], tests: set[Path], exempt: dict[str, str]) -> list[str]:
    """What breaks the mirror, for ``modules`` (paths relative to src/jaxfdi, ``__init__.py``
    left out) and ``tests`` (test files relative to the repository root)."""
    found = []
    for m in sorted(modules):
        want = expected_test(m)
        if m.as_posix() in exempt:
            if want in tests:
                found.append(f"{m}: has {want}; drop its exemption")
            if Path(exempt[m.as_posix()]) not in tests:
                found.append(f"{m}: exempt, but the file said to test it ({exempt[m.as_posix()]}) does not exist")
        elif want not in tests:
            found.append(f"{m}: no test file {want}")
    for key in sorted(set(exempt) - {m.as_posix() for m in modules}):
        found.append(f"exemption for {key}: no such module")
    packages = {m.parent for m in modules if m.parent != Path(".")}
    named = {expected_test(m) for m in modules}
    for t in sorted(tests):
        folder = t.parent.relative_to("tests")
        if folder.parts and folder.parts[0] in CROSS_CUTTING:
            continue
        if folder != Path(".") and folder not in packages:
            found.append(f"{t}: tests/{folder} is neither a package of jaxfdi nor one of {sorted(CROSS_CUTTING)}")
        elif t not in named:
            found.append(f"{t}: names no module of jaxfdi (expected {folder / t.name.removeprefix('test_')} in src/jaxfdi)")
    return found


def package_modules() -> set[Path]:
    return {p.relative_to(PACKAGE) for p in PACKAGE.rglob("*.py") if p.name != "__init__.py"}


def all_test_files() -> set[Path]:
    return {p.relative_to(ROOT) for p in TESTS.rglob("test_*.py")}


def test_every_module_has_its_test_file_and_every_test_file_its_module():
    problems = layout_problems(package_modules(), all_test_files(), EXEMPT)
    assert not problems, "\n".join(problems)


def test_every_test_folder_is_a_package_so_equal_file_names_import():
    """pytest imports a test file as ``<folder>.test_<name>`` (tests/ on sys.path): each folder
    needs its ``__init__.py`` (``tests/sim/test_params.py`` beside ``tests/tuning/test_params.py``)."""
    folders = {p.parent for p in TESTS.rglob("test_*.py")} - {TESTS}
    missing = sorted(str(f.relative_to(ROOT)) for f in folders if not (f / "__init__.py").is_file())
    assert not missing, f"add an empty __init__.py to: {missing}"
    assert not (TESTS / "__init__.py").exists()  # tests/ itself is the import root, not a package


def test_the_layout_checker_catches_violations():
    modules = {Path("fusion.py"), Path("_validation.py"), Path("sim/run.py"), Path("sim/loop.py"), Path("cli/main.py"), Path("cli/__main__.py")}
    good = {Path("tests/test_fusion.py"), Path("tests/test_validation.py"), Path("tests/sim/test_run.py"), Path("tests/sim/test_loop.py")}
    good |= {Path("tests/cli/test_main.py"), Path("tests/docs/test_readme.py"), Path("tests/integration/test_end_to_end.py")}
    assert layout_problems(modules, good, {"cli/__main__.py": "tests/cli/test_main.py"}) == []
    planted = layout_problems(
        modules | {Path("sim/lanes.py")},
        (good - {Path("tests/sim/test_loop.py")}) | {Path("tests/sim/test_runner.py"), Path("tests/test_plumbing.py"), Path("tests/misc/test_x.py")},
        {"cli/__main__.py": "tests/cli/test_gone.py", "sim/old.py": "tests/sim/test_run.py"},
    )
    assert planted == [
        "cli/__main__.py: exempt, but the file said to test it (tests/cli/test_gone.py) does not exist",
        "sim/lanes.py: no test file tests/sim/test_lanes.py",
        "sim/loop.py: no test file tests/sim/test_loop.py",
        "exemption for sim/old.py: no such module",
        "tests/misc/test_x.py: tests/misc is neither a package of jaxfdi nor one of ['docs', 'integration', 'rules']",
        "tests/sim/test_runner.py: names no module of jaxfdi (expected sim/runner.py in src/jaxfdi)",
        "tests/test_plumbing.py: names no module of jaxfdi (expected plumbing.py in src/jaxfdi)",
    ], planted
    assert layout_problems({Path("sim/run.py")}, {Path("tests/sim/test_run.py")}, {"sim/run.py": "tests/sim/test_run.py"}) == [
        "sim/run.py: has tests/sim/test_run.py; drop its exemption"
    ]
