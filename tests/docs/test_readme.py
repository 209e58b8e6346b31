"""The code blocks of README.md and of every documentation page run as written (a
documentation test).

Every fenced block of README.md and of the pages of ``docs/`` is one test: README.md first, then
the pages in the fixed order of ``PAGES`` (every ``docs/*.md`` page must be listed there; the
API pages of ``docs/reference/`` follow), each page's blocks in page order. Each page has its own
work folder, shared by its blocks (like one terminal: ``tuned.json`` written by one block is read
by a later block of the same page), so a page never depends on another. The folder holds a copy
of the repository's scripts and sweep files (``experiments/``, ``benchmarks/``, ``sweeps/``,
without their results), so what the commands write lands there, never in the repository. A fence
without a language (or ``text``) is a drawing, shown and not run; any other language the test
does not know is an error.

* ``bash``: each command line runs in ``bash`` in the work folder, with the venv's ``jaxfdi``
  and ``python`` first on PATH and ``JAX_PLATFORMS=cpu``; it must exit 0. A comment
  ``# prints ... "TEXT"`` on the line claims that TEXT is in its output. The two set-up
  commands at the top (venv + pip install) are not run: they must be the exact strings
  ``.ci/run`` relies on (the test command is the last line of ``.ci/run``).
* ``python``: the block runs in a fresh ``python -c`` in the work folder. A ``print(...)``
  line with a comment ``# -> CLAIM`` claims what it prints: the numbers and the words
  ``T``/``True``, ``F``/``False``, ``nan`` of CLAIM must come out in that order (other words
  are prose). A plain number must equal the printed value to the digits shown (``0.436``:
  within 0.0005); ``~x`` is approximate: within 10 % of ``x`` or 1 unit of its last digit,
  whichever is larger (``~0.04``: 0.03-0.05).
* ``toml``: loaded with the project's own sweep loader (``jaxfdi.sweep.load_sweep``) and
  expanded (``describe``), so the documented format is valid.
* ``json``: must parse (strict JSON); with a ``file NAME`` rule it is written to NAME.

Commands that take minutes are reduced by a rule in an HTML comment immediately before the
block (``<!-- doctest: RULES -->``, one rule per line, ``# ...`` a reason). A rule is
``[SELECTOR =>] ACTION``; SELECTOR is a piece of exactly one command line of the block:

* ``append ARGS``: run the line with ARGS appended (smaller sizes; later options win in
  argparse, so ``--batch-size 256 ... --batch-size 16`` runs with 16).
* ``parse``: do not run; parse the line's exact arguments with the command's own argparse
  parser (``jaxfdi``: ``jaxfdi.cli.build_parser()``, and the ``--config``, ``--start``,
  ``--params`` files read as the command reads them first; a script: its
  ``main()`` in a subprocess, stopped right after ``parse_args``), which proves the command
  and every option shown exist and take the values shown.
* ``replace `OLD` with `NEW```: python blocks: run with that text replaced (smaller sizes).
* ``file NAME``: a json block written to NAME in the work folder before any block runs.
* ``hosts``: the multi-host sweep block. Both commands run at once as two processes on this
  machine through ``jax.distributed``: ``host0:1234`` becomes ``127.0.0.1:<a free port>``,
  ``/nfs/S`` the work folder's ``nfs/S`` and ``S.toml`` a 32-scenario sweep; process 0
  merges the chunks of both.

Compiled programs are kept in jaxfdi's compilation cache (``$JAXFDI_CACHE`` or
``~/.cache/jaxfdi/xla``, as the CLI does) for the python blocks too; that changes only the
compile time of a second run.
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from jaxfdi.compilecache import MIN_COMPILE_SECONDS

ROOT = Path(__file__).resolve().parents[2]
# the pages of docs/ in the order their blocks run (after README.md); docs/reference/ follows
PAGES = (
    "docs/index.md",
    "docs/guide.md",
    "docs/model.md",
    "docs/metrics.md",
    "docs/kinematics.md",
    "docs/supervisor.md",
    "docs/rigid.md",
    "docs/section5.md",
    "docs/residuals.md",
    "docs/tuning.md",
    "docs/sweeps.md",
    "docs/recordings.md",
    "docs/devices.md",
    "docs/performance.md",
    "docs/cli.md",
    "docs/architecture.md",
)
REFERENCE = tuple(sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs" / "reference").glob("*.md")))
DOCUMENTS = ("README.md", *PAGES, *REFERENCE)
TIMEOUT = 300  # s per command: a hung command fails instead of stalling the suite
LANGUAGES = ("bash", "python", "toml", "json")


@dataclass
class Block:
    lang: str
    code: str
    line: int  # line of the opening fence in its document
    rules: list = field(default_factory=list)  # (selector or None, action, argument)
    doc: str = "README.md"  # the document, relative to the repository root

    @property
    def id(self) -> str:
        name = self.doc.removeprefix("docs/").removesuffix(".md")
        return f"{name}-L{self.line}-{self.lang}"

    @property
    def where(self) -> str:
        return f"{self.doc} line {self.line}"


def parse_rules(text: str, where: int, doc: str = "README.md") -> list:
    rules = []
    for raw in text.splitlines():
        rule = raw.strip() if raw.strip().startswith("replace") else re.split(r"\s#", raw)[0].strip()
        if not rule:
            continue
        selector, sep, action = rule.partition("=>")
        if not sep:
            selector, action = None, rule
        else:
            selector = selector.strip()
        action = action.strip()
        verb, _, arg = action.partition(" ")
        if verb not in ("append", "parse", "replace", "file", "hosts"):
            raise ValueError(f"{doc} line {where}: unknown doctest action {action!r}")
        if verb == "replace":
            found = re.fullmatch(r"`([^`]+)` with `([^`]*)`(\s+#.*)?", arg.strip())
            if not found:
                raise ValueError(f"{doc} line {where}: write replace `OLD` with `NEW`, got {arg!r}")
            arg = (found.group(1), found.group(2))
        rules.append((selector, verb, arg.strip() if isinstance(arg, str) else arg))
    return rules


def doc_blocks(text: str | None = None, doc: str = "README.md") -> list[Block]:
    """The fenced code blocks of a document (README.md, or a page of docs/), each with the
    doctest rules of the HTML comment right before it. A fence of an unknown language, or a
    doctest comment that is not right before a block, is an error: nothing is skipped silently;
    a fence without a language (or ``text``) is a drawing, not code, and is left out."""
    lines = ((ROOT / doc).read_text() if text is None else text).splitlines()
    blocks, pending, i = [], None, 0
    while i < len(lines):
        stripped = lines[i].strip()
        if stripped.startswith("<!-- doctest"):
            start = i
            body = [stripped[len("<!-- doctest") :].lstrip(":")]
            while "-->" not in body[-1]:
                i += 1
                body.append(lines[i].strip())
            body[-1] = body[-1].split("-->")[0]
            if pending is not None:
                raise ValueError(f"{doc} line {pending[0] + 1}: doctest comment not followed by a code block")
            pending = (start, "\n".join(body))
        elif stripped.startswith("```"):
            lang = stripped[3:].strip() or "text"
            if lang not in (*LANGUAGES, "text"):
                raise ValueError(f"{doc} line {i + 1}: code block of language {lang!r}; the doc test knows {LANGUAGES}")
            indent = len(lines[i]) - len(lines[i].lstrip())
            j = i + 1
            while lines[j].strip() != "```":
                j += 1
            code = "\n".join(ln[indent:] if ln[:indent].strip() == "" else ln for ln in lines[i + 1 : j]) + "\n"
            rules = parse_rules(pending[1], pending[0] + 1, doc) if pending else []
            if lang == "text" and rules:
                raise ValueError(f"{doc} line {i + 1}: doctest rules before a block that is not code")
            if lang != "text":
                blocks.append(Block(lang, code, i + 1, rules, doc))
            pending, i = None, j
        elif stripped and pending is not None:
            raise ValueError(f"{doc} line {pending[0] + 1}: doctest comment not right before a code block")
        i += 1
    if pending is not None:
        raise ValueError(f"{doc} line {pending[0] + 1}: doctest comment at the end")
    return blocks


BLOCKS = {doc: doc_blocks(doc=doc) for doc in DOCUMENTS}
SETUP = BLOCKS["README.md"][:2]
EXAMPLES = BLOCKS["README.md"][2:] + [block for doc in DOCUMENTS[1:] for block in BLOCKS[doc]]


# --- running things -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def folders() -> dict:
    """The work folders, one per document, each made when its document's first block runs."""
    return {}


@pytest.fixture
def work(block: Block, folders: dict, tmp_path_factory) -> Path:
    """The folder of the block's document, with the scripts and sweep files a user runs from the
    repository root (copies, without their results: nothing is written into the repo)."""
    if block.doc not in folders:
        work = tmp_path_factory.mktemp(block.doc.removeprefix("docs/").removesuffix(".md").replace("/", "-"))
        for folder, pattern in (("experiments", "*.py"), ("benchmarks", "*.py"), ("sweeps", "*.toml")):
            (work / folder).mkdir()
            for f in (ROOT / folder).glob(pattern):
                shutil.copy2(f, work / folder / f.name)
        for shown in BLOCKS[block.doc]:  # files the page shows (``file NAME``), there before any command runs
            for _, verb, name in shown.rules:
                if verb == "file":
                    (work / name).write_text(shown.code)
        folders[block.doc] = work
    return folders[block.doc]


def environment() -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    cache = env.get("JAXFDI_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "jaxfdi", "xla")
    env.setdefault("JAX_COMPILATION_CACHE_DIR", cache)
    env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", str(MIN_COMPILE_SECONDS))
    return env


def run(cmd, cwd: Path, what: str, shell: bool = False) -> str:
    proc = subprocess.run(
        cmd, cwd=cwd, env=environment(), capture_output=True, text=True, timeout=TIMEOUT, shell=shell, executable="/bin/bash" if shell else None
    )
    if proc.returncode != 0:
        pytest.fail(f"{what} exited {proc.returncode}\n--- stdout\n{proc.stdout[-4000:]}\n--- stderr\n{proc.stderr[-4000:]}")
    return proc.stdout + proc.stderr


def split_comment(line: str) -> tuple[str, str]:
    """``command  # comment`` -> (command, comment), a ``#`` inside quotes is not a comment."""
    quote = None
    for k, ch in enumerate(line):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (k == 0 or line[k - 1].isspace()):
            return line[:k].rstrip(), line[k + 1 :].strip()
    return line.rstrip(), ""


def command_lines(code: str) -> list[tuple[str, str]]:
    """(command, comment) of each command of a bash block (``\\`` continuations joined)."""
    out, buf = [], ""
    for line in code.splitlines():
        if line.rstrip().endswith("\\"):
            buf += line.rstrip()[:-1] + " "
            continue
        cmd, comment = split_comment(buf + line)
        buf = ""
        if cmd.strip():
            out.append((cmd.strip(), comment))
    return out


def rule_for(block: Block, cmd: str, used: set):
    for k, (selector, verb, arg) in enumerate(block.rules):
        if selector is not None and selector in cmd:
            used.add(k)
            return verb, arg
    return None, None


PARSE_SCRIPT = r"""
import argparse, json, runpy, sys
class Parsed(BaseException):
    pass
parse_args = argparse.ArgumentParser.parse_args
def stop(self, args=None, namespace=None):
    raise Parsed(vars(parse_args(self, args, namespace)))
argparse.ArgumentParser.parse_args = stop
for argv in json.loads(sys.argv[1]):
    sys.argv = argv
    try:
        runpy.run_path(argv[0], run_name="__main__")
    except Parsed as done:
        print("parsed", argv[0], json.dumps({k: str(v) for k, v in done.args[0].items()}))
    else:
        raise SystemExit(argv[0] + " ran to the end without parsing arguments")
"""


def parse_jaxfdi(cmd: str, cwd: Path) -> None:
    """``jaxfdi ...`` parsed by the CLI's own parser, and the files it reads first checked as
    it reads them: ``tune --config`` (``resolve_options``), ``--start`` and ``--params``
    (``io.load_params``)."""
    from jaxfdi.cli import build_parser

    argv = shlex.split(cmd)
    try:
        args = build_parser().parse_args(argv[1:])
    except SystemExit as exc:
        pytest.fail(f"{cmd!r} does not parse (argparse exit {exc.code})")
    from jaxfdi import io
    from jaxfdi.cli import tune as cli_tune

    here = os.getcwd()
    os.chdir(cwd)
    try:
        if argv[1] == "tune":
            cli_tune.resolve_options(args)
        for name in ("start", "params"):
            if getattr(args, name, None) is not None:
                io.load_params(getattr(args, name))
    except ValueError as exc:
        pytest.fail(f"{cmd!r}: {exc}")
    finally:
        os.chdir(here)


def parse_scripts(cmds: list[str], cwd: Path) -> None:
    """``python SCRIPT.py ARGS`` lines parsed by each script's own parser, in one subprocess."""
    argvs = [shlex.split(c)[1:] for c in cmds]
    assert all(shlex.split(c)[0] == "python" and a[0].endswith(".py") for c, a in zip(cmds, argvs)), cmds
    out = run([sys.executable, "-c", PARSE_SCRIPT, json.dumps(argvs)], cwd, f"parsing {cmds}")
    assert out.count("parsed ") == len(cmds), out


# --- claims --------------------------------------------------------------------------------

TOKEN = re.compile(r"(~?)(?<![\w.])([-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?)(?![\w.])|\b(True|False|T|F|nan|inf)\b")
WORDS = {"T": True, "True": True, "F": False, "False": False, "nan": "nan", "inf": "inf"}


def tokens(text: str) -> list:
    """Numbers as (value, decimals, approximate), words as True/False/'nan'/'inf'."""
    out = []
    for m in TOKEN.finditer(text):
        if m.group(3):
            out.append(WORDS[m.group(3)])
        else:
            num = m.group(2)
            mantissa, _, exp = num.lower().partition("e")
            decimals = len(mantissa.partition(".")[2]) - (int(exp) if exp else 0)
            out.append((float(num), decimals, m.group(1) == "~"))
    return out


def matches(claim: list, printed: list) -> bool:
    if len(claim) != len(printed):
        return False
    for c, p in zip(claim, printed):
        if isinstance(c, tuple):
            if not isinstance(p, tuple):
                return False
            value, decimals, approx = c
            unit = 10.0**-decimals
            tol = max(0.1 * abs(value), unit) if approx else 0.5 * unit * (1 + 1e-9) + 1e-12
            if not math.isfinite(p[0]) or abs(p[0] - value) > tol:
                return False
        elif c != p:
            return False
    return True


def check_claims(claims: list[tuple[int, str]], output: str, block: Block) -> None:
    """Each claim matches a printed line, in order."""
    lines, k = output.splitlines(), 0
    for number, claim in claims:
        want = tokens(claim)
        assert want, f"{block.doc} line {number}: claim {claim!r} states no value"
        while k < len(lines) and not matches(want, tokens(lines[k])):
            k += 1
        if k == len(lines):
            pytest.fail(f"{block.doc} line {number}: claim '-> {claim}' not printed; the block printed:\n{output[-3000:]}")
        k += 1


# --- the tests -----------------------------------------------------------------------------


def test_setup_commands_are_the_ones_ci_runs():
    """Not run (they make a venv): the README's set-up lines are exactly what .ci/run runs."""
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    assert [b.lang for b in SETUP] == ["bash", "bash"]
    assert SETUP[1].code.strip() == ci
    assert SETUP[0].code.strip() == ci.replace("pip install -e '.[test]'", "pip install -e .").replace("python -m pytest -q", "jaxfdi demo")


def test_claim_matching():
    assert matches(tokens("[2.4, 0.0]"), tokens("[2.4 0. ]"))
    assert matches(tokens("~0.023 s, [F, T, F]"), tokens("0.022999978 [False  True False]"))
    assert not matches(tokens("~0.04 s"), tokens("0.022999978"))
    assert matches(tokens("[nan, ~0.436, nan] [nan, 0.436, nan]: theta_2(t_f)"), tokens("[      nan 0.4356423       nan] [      nan 0.4356792       nan]"))
    assert not matches(tokens("0.436"), tokens("0.4366"))
    assert matches(tokens("1e-4"), tokens("0.0001")) and not matches(tokens("[T, F]"), tokens("[ True  True]"))


def test_rules_are_read():
    text = (
        "<!-- doctest:\nfoo --x => append --n 2   # smaller\nbar.py => parse\n-->\n```bash\nfoo --x\npython bar.py\n```\n"
        "<!-- doctest: replace `a=1` with `a=2` -->\n```python\nprint(1)\n```\n"
    )
    bash, py = doc_blocks(text)
    assert bash.rules == [("foo --x", "append", "--n 2"), ("bar.py", "parse", "")]
    assert py.rules == [(None, "replace", ("a=1", "a=2"))]
    with pytest.raises(ValueError, match="language"):
        doc_blocks("```sh\nls\n```\n")
    with pytest.raises(ValueError, match="not right before"):
        doc_blocks("<!-- doctest: parse -->\ntext\n```bash\nls\n```\n")
    assert doc_blocks("```\na drawing\n```\n```text\nanother\n```\n") == []
    with pytest.raises(ValueError, match="not code"):
        doc_blocks("<!-- doctest: parse -->\n```\na drawing\n```\n")
    with pytest.raises(ValueError, match="docs/x.md line 1"):
        doc_blocks("```sh\nls\n```\n", doc="docs/x.md")


def test_every_page_is_run_in_a_fixed_order():
    """A new page of docs/ must be placed in PAGES, so its blocks run, in a known order."""
    pages = {p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").glob("*.md")}
    assert set(PAGES) == pages and len(PAGES) == len(pages), f"add to PAGES: {sorted(pages - set(PAGES))}; gone: {sorted(set(PAGES) - pages)}"
    with_code = [doc for doc in PAGES if BLOCKS[doc]]
    assert len(with_code) >= 8 and len(EXAMPLES) >= 16, (with_code, len(EXAMPLES))


def test_parse_rejects_what_the_cli_rejects(tmp_path):
    parse_jaxfdi("jaxfdi sweep S.toml --out o --num-processes 2 --process-id 1", tmp_path)
    with pytest.raises(pytest.fail.Exception, match="does not parse"):
        parse_jaxfdi("jaxfdi tune --no-such-option 1", tmp_path)
    (tmp_path / "bad.json").write_text('{"iterations": 2, "colour": 1}')
    with pytest.raises(pytest.fail.Exception, match="unknown keys"):
        parse_jaxfdi("jaxfdi tune --config bad.json", tmp_path)
    with pytest.raises(pytest.fail.Exception, match="does not exist"):
        parse_jaxfdi("jaxfdi demo --params missing.json", tmp_path)


@pytest.mark.parametrize("block", EXAMPLES, ids=[b.id for b in EXAMPLES])
def test_doc_block(block: Block, work: Path):
    used: set = set()
    if block.lang == "json":
        json.loads(block.code, parse_constant=lambda c: pytest.fail(f"{block.where}: {c} is not JSON"))
        for k, (_, verb, name) in enumerate(block.rules):
            assert verb == "file" and (work / name).read_text() == block.code, block.rules
            used.add(k)
    elif block.lang == "toml":
        from jaxfdi import sweep

        path = work / f"doc_line_{block.line}.toml"
        path.write_text(block.code)
        spec = sweep.load_sweep(path)
        assert spec.n_scenarios > 0 and sweep.describe(spec)
    elif block.lang == "python":
        code = block.code
        for k, (_, verb, arg) in enumerate(block.rules):
            assert verb == "replace", f"python blocks take replace rules, got {verb}"
            assert arg[0] in code, f"{block.where}: replace: {arg[0]!r} is not in the block"
            code = code.replace(arg[0], arg[1])
            used.add(k)
        claims = []
        for n, line in enumerate(block.code.splitlines(), start=block.line + 1):
            cmd, comment = split_comment(line)
            claim = comment.split("-> ", 1)[1] if "-> " in comment else ""
            if "print(" in cmd and claim:
                claims.append((n, claim))
            elif re.match(r"\s*(~|-?\d|\[|True\b|False\b|T\b|F\b)", claim):
                pytest.fail(f"{block.doc} line {n}: the claim '-> {claim}' is not printed: print(...) the value")
        output = run([sys.executable, "-c", code], work, f"python block at {block.where}")
        check_claims(claims, output, block)
    elif any(verb == "hosts" for _, verb, _ in block.rules):
        run_two_hosts(block, work)
        used.update(range(len(block.rules)))
    else:  # bash
        lines = [cmd for cmd, _ in command_lines(block.code)]
        for selector, _, _ in block.rules:
            hits = [cmd for cmd in lines if selector is not None and selector in cmd]
            assert len(hits) == 1, f"{block.where}: rule selector {selector!r} must match one command line, matches {hits}"
        scripts = []
        for cmd, comment in command_lines(block.code):
            verb, arg = rule_for(block, cmd, used)
            if verb == "parse":
                if cmd.startswith("jaxfdi "):
                    parse_jaxfdi(cmd, work)
                else:
                    scripts.append(cmd)
                continue
            assert verb in (None, "append"), f"{block.where}: {verb} is not a rule for a bash line"
            out = run(cmd + (" " + arg if verb == "append" else ""), work, f"{block.where}: {cmd!r}", shell=True)
            if comment.startswith("prints"):
                for text in re.findall(r'"([^"]+)"', comment):
                    assert text in out, f"{cmd!r} should print {text!r}; it printed:\n{out[-3000:]}"
        if scripts:
            parse_scripts(scripts, work)
    unused = [block.rules[k] for k in range(len(block.rules)) if k not in used]
    assert not unused, f"{block.where}: doctest rules that match no line: {unused}"


TINY_SWEEP = """\
[sweep]
name = "S"
samples = 4
steps = 200
chunk_size = 8
[scenario]
fault = "all"
[outputs]
plots = false
"""


def run_two_hosts(block: Block, work: Path) -> None:
    """The two-host block for real: two processes on localhost, one jax.distributed cluster."""
    cmds = [cmd for cmd, _ in command_lines(block.code)]
    assert len(cmds) == 2 and all("--coordinator host0:1234" in c and "/nfs/S" in c for c in cmds), cmds
    assert [shlex.split(c)[-2:] for c in cmds] == [["--process-id", "0"], ["--process-id", "1"]]
    (work / "S.toml").write_text(TINY_SWEEP)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    local = [c.replace("host0:1234", f"127.0.0.1:{port}").replace("/nfs/S", "nfs/S") + " --no-progress" for c in cmds]
    procs = [
        subprocess.Popen(c, shell=True, executable="/bin/bash", cwd=work, env=environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for c in local
    ]
    try:
        outs = [p.communicate(timeout=TIMEOUT)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for c, p, out in zip(local, procs, outs):
        assert p.returncode == 0, f"{c!r} exited {p.returncode}:\n{out[-3000:]}"
    assert "process 0 of 2" in outs[0] and "process 1 of 2" in outs[1]
    assert "process 1: chunks done; process 0 merges" in outs[1]
    results = np.load(work / "nfs" / "S" / "results.npz")
    assert len(results["index"]) == 32 and sorted(results["index"].tolist()) == list(range(32))
