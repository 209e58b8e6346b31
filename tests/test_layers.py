"""House rules checked on the source: no module, test, benchmark or experiment uses another
module's private names, and only the command-line modules import the command line."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted(p for d in ("src/jaxfdi", "tests", "benchmarks", "experiments") for p in (ROOT / d).rglob("*.py"))


def private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def jaxfdi_module(module: str | None, level: int) -> bool:
    return level > 0 or (module or "").split(".")[0] == "jaxfdi"


def violations(source: str, path: str = "<string>", in_package: bool = False) -> list[str]:
    """Private names taken from jaxfdi modules (``from m import _x``, ``m._x`` on an imported
    jaxfdi module), and, for library modules, imports of the command line."""
    tree = ast.parse(source, path)
    found, aliases = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and jaxfdi_module(node.module, node.level):
            for a in node.names:
                if private(a.name):
                    found.append(f"{path}:{node.lineno}: imports private name {a.name} from {node.module}")
                aliases.add(a.asname or a.name)  # may be a module (from jaxfdi import sweep as sw)
            target = node.module or ""
            if in_package and (target.startswith("cli") or target.startswith("jaxfdi.cli") or any(a.name.startswith("cli") for a in node.names)):
                found.append(f"{path}:{node.lineno}: library module imports the command line ({target})")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "jaxfdi":
                    aliases.add(a.asname or a.name.split(".")[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and private(node.attr):
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in aliases:
                found.append(f"{path}:{node.lineno}: uses private name {node.attr} of {base.id}")
    return found


def test_no_private_names_across_modules_and_no_cli_imports_in_the_library():
    problems = []
    for p in SOURCES:
        rel = p.relative_to(ROOT)
        in_package = rel.parts[0] == "src" and not p.name.startswith("cli")
        problems += violations(p.read_text(), str(rel), in_package)
    assert not problems, "\n".join(problems)


def test_the_checker_catches_violations():
    bad = (
        "from jaxfdi.simulate import _cast\n"
        "from jaxfdi import plotting\n"
        "plotting._save(None, 'x')\n"
        "import jaxfdi\n"
        "jaxfdi.parallel._backends_started()\n"
        "from .cli_demo import run_chunked\n"
    )
    found = violations(bad, "bad.py", in_package=True)
    assert len(found) == 4, found
    assert not violations("from jaxfdi.sim.run import cast_floats\nimport numpy as np\nnp._NoValue\n", "ok.py", True)
