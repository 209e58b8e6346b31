"""The documentation site (mkdocs.yml: README.md as the home page, the pages of docs/, the API
reference from the docstrings) builds with warnings as errors, so none of them can rot."""

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="")
PACKAGE = ROOT / "src" / "jaxfdi"


def api_units() -> set[str]:
    """The subpackages and public top-level modules of jaxfdi: each has its page in docs/reference/."""
    packages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    return packages | {p.stem for p in PACKAGE.glob("*.py") if not p.stem.startswith("_")}


def test_every_subpackage_and_module_has_an_api_page():
    pages = {p.stem for p in (ROOT / "docs" / "reference").glob("*.md")} - {"index"}
    assert pages == api_units(), (
        f"add docs/reference/NAME.md (and its line in mkdocs.yml's nav) for {sorted(api_units() - pages)}; no such unit: {sorted(pages - api_units())}"
    )
    for unit in pages:
        assert f"::: jaxfdi.{unit}\n" in (ROOT / "docs" / "reference" / f"{unit}.md").read_text(), unit


def test_the_site_builds_without_warnings(tmp_path):
    """``mkdocs build --strict``: a broken link or anchor, a page left out of the nav, a docstring
    griffe cannot read or a module without an API page fails the build."""
    site = tmp_path / "site"
    env = dict(ENV, NO_MKDOCS_2_WARNING="1")  # mkdocs-material's banner about MkDocs 2.0, not a warning about this site
    cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"), "--site-dir", str(site)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0 and "WARNING" not in proc.stderr, proc.stderr[-5000:]
    for page in (ROOT / "docs").glob("*.md"):  # every page of docs/, and the home page
        assert (site / f"{page.stem}.html").stat().st_size > 10_000, page.name
    home = (site / "index.html").read_text()
    assert "Who it is for." in home and "Fault Detection of the Actuator" in home  # the README is the home page
    for img in re.findall(r'<img[^>]* src="([^"]+)"', home):
        assert (site / img).is_file(), img  # figures inside docs/ and copies of those outside it
    top = (site / "reference" / "index.html").read_text()
    for name in ("simulate", "sample_scenarios", "nearest_reachable", "tune", "load_sweep"):
        assert f"<code>{name}</code>" in top, name  # the table of the names jaxfdi exports
    for unit, names in {"sim": ("simulate", "sample_scenarios"), "kinematics": ("nearest_reachable",), "tuning": ("tune",), "sweep": ("load_sweep",)}.items():
        page = (site / "reference" / f"{unit}.html").read_text()
        assert (site / "reference" / f"{unit}.html").stat().st_size > 20_000, unit
        for name in names:
            assert re.search(rf'id="jaxfdi\.{unit}\.[\w.]*\b{name}"', page), (unit, name)  # its documented entry
    for unit in api_units():
        assert (site / "reference" / f"{unit}.html").is_file(), unit
