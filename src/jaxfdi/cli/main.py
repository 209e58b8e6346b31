"""The ``jaxfdi`` command line: one sub-command per job.

Each command module exposes ``register(subparsers)``, which adds its parser and sets
``func`` to a callable taking the parsed namespace and returning an exit status. Bad input
(``ValueError``) is printed as ``error: ...`` with exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
import traceback

from jaxfdi.cli import compare, demo, identify, kinematics, replay, sensitivity, sweep, tune
from jaxfdi.compilecache import enable_compilation_cache

COMMAND_MODULES = (demo, kinematics, tune, sweep, sensitivity, compare, identify, replay)


def build_parser() -> argparse.ArgumentParser:
    """The parser; ``parser.commands`` maps each command name to its sub-parser."""
    parser = argparse.ArgumentParser(
        prog="jaxfdi",
        description="Batch simulation of blocked-actuator fault detection, isolation and tolerance in a planar arm.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in COMMAND_MODULES:
        module.register(sub)
    parser.commands = dict(sub.choices)
    return parser


def parse(parser: argparse.ArgumentParser, argv) -> argparse.Namespace:
    """``parse_args``, but an unknown option gets the nearest known one as a suggestion
    (``--senarios``: did you mean ``--scenarios``?) and the command's own usage line."""
    args, extras = parser.parse_known_args(argv)
    if extras:
        command = parser.commands[args.command]
        known = sorted(set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", command.format_help())))
        hints = []
        for token in extras:
            close = difflib.get_close_matches(token.split("=")[0], known, n=1, cutoff=0.6) if token.startswith("--") else []
            hints.append(f"{token} (did you mean {close[0]}?)" if close else token)
        command.error(f"unrecognized arguments: {' '.join(hints)}")
    return args


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse(parser, argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # what a resume command repeats
    enable_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system said no: name the file, no traceback
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception:  # not the user's input: a bug, shown in full
        traceback.print_exc()
        print("error: an internal error in jaxfdi (a bug, not your input); please report it with the traceback above", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
