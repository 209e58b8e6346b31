"""House rules checked on the source (docs/architecture.md, "What may import what").

- Layers: a unit (a subpackage, or a top-level module) imports only units of a lower layer,
  and no module import cycle exists anywhere in the package.
- Only ``jaxfdi.cli`` prints, draws progress bars (tqdm) or names a command-line flag; nothing
  in the library imports ``cli``; only ``viz`` imports matplotlib and only ``cli`` imports ``viz``.
- No module, test, benchmark or experiment uses another module's private names.

Each rule has a negative case below: the checker must find a planted violation.
"""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "src" / "jaxfdi"
# every source but this file, whose negative cases plant violations on purpose
SOURCES = sorted(p for d in ("src/jaxfdi", "tests", "benchmarks", "experiments") for p in (ROOT / d).rglob("*.py") if p != Path(__file__).resolve())

# unit -> layer; a unit may import units of strictly lower layers (and itself)
LAYERS = {
    "_validation": 0,
    "batching": 1,
    "seeds": 1,
    "fusion": 1,
    "fastmath": 1,
    "cores": 1,  # the CPU device split, for kinematics and sim alike
    "compilecache": 1,  # compiled programs on disk, for the CLI and scripts
    "core": 2,
    "dynamics": 2,
    "kinematics": 3,
    "plants": 3,
    "residuals": 4,
    "sim": 5,
    "io": 6,
    "report": 6,
    "data": 6,  # recordings in, replayed through the simulator's generator and detector
    "tuning": 7,
    "sweep": 7,
    "sensitivity": 7,
    "identify": 7,  # the nominal model fitted to recordings
    "steps": 7,  # resumable multi-step runs (the experiments)
    "__init__": 8,  # the public namespace: everything but viz and cli
    "viz": 9,
    "cli": 10,
}
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]+")


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def unit(module: str) -> str:
    parts = module.split(".")
    return "__init__" if len(parts) == 1 else parts[1]


def library_sources() -> dict:
    return {module_name(p): p.read_text() for p in sorted(PACKAGE.rglob("*.py"))}


def imported_modules(module: str, tree: ast.AST, known: set) -> list[tuple[int, str]]:
    """``(line, jaxfdi module)`` for every import of a jaxfdi module in ``tree``."""
    out = []
    package = module if module in known and any(k.startswith(module + ".") for k in known) else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "jaxfdi"]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            if base.split(".")[0] != "jaxfdi":
                continue
            for a in node.names:  # "from jaxfdi import io" imports a module
                out.append((node.lineno, f"{base}.{a.name}" if f"{base}.{a.name}" in known else base))
    return out


def layer_violations(sources: dict) -> list[str]:
    """Layer, cycle, print/progress-bar/flag, cli and matplotlib rules on ``{module: source}``."""
    known, found, graph = set(sources), [], {}
    for mod, text in sources.items():
        tree = ast.parse(text, mod)
        me = unit(mod)
        graph[mod] = set()
        for line, target in imported_modules(mod, tree, known):
            graph[mod].add(target)
            other = unit(target)
            if other == me:
                continue
            if other == "cli":
                found.append(f"{mod}:{line}: imports the command line ({target})")
            elif LAYERS[other] >= LAYERS[me]:
                found.append(f"{mod}:{line}: layer {me} ({LAYERS[me]}) imports {target} (layer {other}, {LAYERS[other]})")
        if me == "cli":
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
                found.append(f"{mod}:{node.lineno}: prints (only the command line prints)")
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                for n in names:
                    if n.split(".")[0] == "tqdm":
                        found.append(f"{mod}:{node.lineno}: draws progress bars (tqdm; take a progress callback)")
                    if n.split(".")[0] == "matplotlib" and me != "viz":
                        found.append(f"{mod}:{node.lineno}: imports matplotlib outside viz")
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and FLAG.search(node.value):
                found.append(f"{mod}:{node.lineno}: names a command-line flag {FLAG.search(node.value).group()!r}")
    found += [f"import cycle: {' -> '.join(c)}" for c in cycles(graph)]
    return found


def cycles(graph: dict) -> list[list[str]]:
    """One cycle per strongly connected part of ``graph`` that has one (depth-first search)."""
    state, stack, out = {}, [], []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                out.append(stack[stack.index(m) :] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
    return out


def test_layers_cycles_and_command_line_rules_hold_in_the_package():
    problems = layer_violations(library_sources())
    assert not problems, "\n".join(problems)


def test_every_unit_of_the_package_has_a_layer():
    units = {unit(m) for m in library_sources()}
    assert units == set(LAYERS), units ^ set(LAYERS)


def test_the_layer_checker_catches_violations():
    bad = {
        "jaxfdi": "",
        "jaxfdi.core": "",
        "jaxfdi.core.arm": "from jaxfdi.sim.run import simulate\n",  # core imports sim
        "jaxfdi.sim": "",
        "jaxfdi.sim.run": "from jaxfdi.sim.loop import step\nprint('hi')\n",  # prints
        "jaxfdi.sim.loop": "from jaxfdi.sim import run\nfrom tqdm import tqdm\n",  # cycle, progress bar
        "jaxfdi.sweep": "",
        "jaxfdi.sweep.runner": "from jaxfdi.cli import main\nimport matplotlib\nX = 'pass --resume'\n",  # cli, matplotlib, flag
        "jaxfdi.tuning": "",
        "jaxfdi.tuning.train": "from jaxfdi import sweep\n",  # sibling tools are independent
        "jaxfdi.cli": "",
        "jaxfdi.cli.main": "from jaxfdi.viz import figures\nprint('--ok')\n",  # allowed in cli
        "jaxfdi.viz": "",
        "jaxfdi.viz.figures": "import matplotlib\n",  # allowed in viz
    }
    found = layer_violations(bad)
    expected = [
        "core.arm:1: layer core",
        "sim.run:2: prints",
        "tqdm",
        "imports the command line",
        "matplotlib outside viz",
        "'--resume'",
        "layer tuning (7) imports jaxfdi.sweep",
        "import cycle: jaxfdi.sim.run -> jaxfdi.sim.loop -> jaxfdi.sim.run",
    ]
    for e in expected:
        assert any(e in f for f in found), (e, found)
    assert len(found) == len(expected), found


# ----------------------------------------------------------------------------- private names


def private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_violations(source: str, path: str = "<string>") -> list[str]:
    """Private names taken from jaxfdi modules (``from m import _x``, ``m._x`` on an imported
    jaxfdi module)."""
    tree = ast.parse(source, path)
    found, aliases = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level > 0 or (node.module or "").split(".")[0] == "jaxfdi"):
            for a in node.names:
                if private(a.name):
                    found.append(f"{path}:{node.lineno}: imports private name {a.name} from {node.module}")
                aliases.add(a.asname or a.name)  # may be a module (from jaxfdi import sweep as sw)
        elif isinstance(node, ast.Import):
            aliases.update(a.asname or "jaxfdi" for a in node.names if a.name.split(".")[0] == "jaxfdi")
    for node in ast.walk(tree):  # code in strings (scripts run in a subprocess) too
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and "jaxfdi" in node.value and "import" in node.value:
            try:
                found += private_violations(node.value, f"{path}:{node.lineno} (code in a string)")
            except SyntaxError:
                pass
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and private(node.attr):
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in aliases:
                found.append(f"{path}:{node.lineno}: uses private name {node.attr} of {base.id}")
    return found


def test_no_private_names_across_modules():
    problems = [v for p in SOURCES for v in private_violations(p.read_text(), str(p.relative_to(ROOT)))]
    assert not problems, "\n".join(problems)


def test_the_private_name_checker_catches_violations():
    bad = "from jaxfdi.sim.run import _cast\nfrom jaxfdi.viz import figures\nfigures._save(None, 'x')\nimport jaxfdi\njaxfdi.sim.devices._started()\n"
    assert len(private_violations(bad, "bad.py")) == 3, private_violations(bad, "bad.py")
    assert not private_violations("from jaxfdi.sim.run import cast_floats\nimport numpy as np\nnp._NoValue\n", "ok.py")
    in_string = 'CODE = """\nfrom jaxfdi import tuning\ntuning._value_and_grad\n"""\n'
    assert len(private_violations(in_string, "script.py")) == 1
