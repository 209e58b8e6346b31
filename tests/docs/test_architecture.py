"""docs/architecture.md matches the code: every module it names exists, every module and
package of jaxfdi is named in it, and every name the README and the docs pages document can be
imported."""

import importlib
import re
from pathlib import Path

import jaxfdi

ROOT = Path(__file__).resolve().parents[2]
DOC = (ROOT / "docs" / "architecture.md").read_text()
MODULES = {p.relative_to(ROOT / "src").as_posix() for p in (ROOT / "src" / "jaxfdi").rglob("*.py")}
PACKAGES = {p.parent.relative_to(ROOT / "src").as_posix() + "/" for p in (ROOT / "src" / "jaxfdi").rglob("__init__.py")} - {"jaxfdi/"}


def test_every_module_the_map_names_exists_and_every_module_is_named():
    named = set(re.findall(r"`(jaxfdi/[\w/]+\.py)`", DOC))
    assert named - MODULES == set(), f"named in docs/architecture.md but missing: {sorted(named - MODULES)}"
    unnamed = {m for m in MODULES - named if not m.endswith("/__init__.py")}
    assert unnamed == set(), f"modules missing from docs/architecture.md: {sorted(unnamed)}"


def test_every_package_has_its_paragraph():
    headed = set(re.findall(r"\*\*`(jaxfdi/\w+/)`\*\*", DOC))
    assert headed == PACKAGES, headed ^ PACKAGES


def test_the_layer_order_in_the_doc_is_the_one_the_layer_test_enforces():
    from rules.test_layers import LAYERS

    for unit, layer in LAYERS.items():
        if unit == "__init__":
            assert f"`jaxfdi/__init__.py` ({layer})" in DOC
        else:
            assert re.search(rf"`{unit}`[^<]*?\({layer}\)", DOC), (unit, layer)


def test_every_name_the_readme_documents_imports():
    """Every ``jaxfdi.x.y`` that README.md or a page of docs/ (the API pages included) names."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    text = "\n".join(page.read_text() for page in pages)
    names = set(re.findall(r"\bjaxfdi((?:\.[A-Za-z_]\w*)+)", text))
    assert len(names) > 20, names
    for dotted in sorted(names):
        obj, parts = jaxfdi, dotted.lstrip(".").split(".")
        for i, part in enumerate(parts):
            if not hasattr(obj, part):  # a module not imported by the package namespace
                obj = importlib.import_module("jaxfdi." + ".".join(parts[: i + 1]))
            else:
                obj = getattr(obj, part)
    for name in ("simulate", "Scenario", "SimParams", "Metrics", "tune", "load_sweep", "nearest_reachable", "configure_cpu"):
        assert name in dir(jaxfdi), name
