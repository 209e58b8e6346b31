"""mkdocs hooks (``hooks:`` in mkdocs.yml): the repository's front page and figures in the site.

* The home page ``index.md`` shows README.md, so the front page has one source; CHANGELOG.md
  becomes the page ``changelog.md``. Their links are relative to the repository root.
* The API home ``reference/index.md`` gets the table of the names ``jaxfdi`` exports (read from
  ``src/jaxfdi/__init__.py`` by griffe, as mkdocstrings reads it), each linked to its entry on
  its subpackage's page, so the table cannot fall behind the package.
* A link to a repository file outside ``docs/`` (``../sweeps/figures/x.png`` from a page,
  ``experiments/results/...`` from the README) points at a copy of that file under ``_repo/``
  in the site, so the images show on GitHub and in the site alike; a link to README.md or
  CHANGELOG.md points at their pages. A link to a file that does not exist is left as it is,
  and ``mkdocs build --strict`` fails on it.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path

import griffe
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
REPO = "_repo"  # the site folder that holds the copies of repository files
LINK = re.compile(r"(!?\[[^\]\n]*\]\()([^)\s]+)(\))")
NOT_RELATIVE = re.compile(r"^([a-z][a-z0-9+.-]*:|#|/)")
API_TABLE = "<!-- the names of jaxfdi: filled in by docs/hooks.py -->"
PAGES = {"README.md": "index.md", "CHANGELOG.md": "changelog.md"}  # repository file -> site page


def _relink(link: str, page: str, root_relative: bool) -> tuple[str, str | None]:
    """(the link as the site needs it, the repository file to copy under ``_repo/`` or None)."""
    if NOT_RELATIVE.match(link):
        return link, None
    path, hash_, anchor = link.partition("#")
    here = posixpath.dirname(page)
    target = posixpath.normpath(path if root_relative else posixpath.join("docs", here, path))
    copy = None
    if target.startswith("docs/"):
        new = target[len("docs/") :]
    elif target in PAGES:
        new = PAGES[target]
    elif (ROOT / target).is_file():
        new, copy = f"{REPO}/{target}", target
    else:
        return link, None  # left for mkdocs to report
    return posixpath.relpath(new, here or ".") + hash_ + anchor, copy


def _rewrite(markdown: str, page: str, root_relative: bool) -> tuple[str, set[str]]:
    copies = set()

    def fix(m: re.Match) -> str:
        link, copy = _relink(m.group(2), page, root_relative)
        if copy:
            copies.add(copy)
        return m.group(1) + link + m.group(3)

    return LINK.sub(fix, markdown), copies


def _source(page: str, files) -> tuple[str, bool]:
    """The markdown of a site page and whether its links are relative to the repository root."""
    for source, name in PAGES.items():
        if page == name:
            return (ROOT / source).read_text(encoding="utf-8"), True
    return Path(files.get_file_from_path(page).abs_src_path).read_text(encoding="utf-8"), False


def _summary(obj) -> str:
    doc = obj.docstring.value.strip() if obj.docstring else ""
    first = doc.split("\n\n", 1)[0].replace("\n", " ")
    return first.replace("|", "\\|")


def api_table() -> str:
    """The names ``import jaxfdi`` offers: subpackages and modules, then every other name, each
    linked (an autorefs link) to the object it is, on the API page that documents it. A module
    without an API page fails the strict build here (an unresolved link)."""
    package = griffe.load("jaxfdi", search_paths=[str(ROOT / "src")], resolve_aliases=True)
    modules, names = [], []
    for name, member in package.members.items():
        if name.startswith("_"):
            continue
        target = member.final_target if member.is_alias else member
        shown = target.is_module or target.docstring  # mkdocstrings shows only what has a docstring
        label = f"[`{name}`][{target.path}]" if shown else f"`{name}`"
        row = f"| {label} | `{target.path}` | {_summary(target)} |"
        (modules if target.is_module else names).append(row)
    head = "| name | defined in | what it is |\n|---|---|---|"
    return "\n".join(["## Subpackages and modules", "", head, *sorted(modules), "", "## Names", "", head, *names, ""])


def on_files(files, config):
    """The CHANGELOG page, and a copy of every repository file that a page links to."""
    files.append(File.generated(config, "changelog.md", abs_src_path=str(ROOT / "CHANGELOG.md")))
    copies = set()
    for f in list(files):
        if f.src_uri.endswith(".md"):
            markdown, root_relative = _source(f.src_uri, files)
            copies |= _rewrite(markdown, f.src_uri, root_relative)[1]
    for target in sorted(copies):
        files.append(File.generated(config, f"{REPO}/{target}", abs_src_path=str(ROOT / target)))
    return files


def on_page_markdown(markdown, page, config, files):
    """The home page shows the README; every page's links that leave ``docs/`` are pointed at
    the site's pages and copies."""
    src = page.file.src_uri
    if src in PAGES.values():
        markdown = _source(src, files)[0]
        return _rewrite(markdown, src, root_relative=True)[0]
    if API_TABLE in markdown:
        markdown = markdown.replace(API_TABLE, api_table())
    return _rewrite(markdown, src, root_relative=False)[0]
