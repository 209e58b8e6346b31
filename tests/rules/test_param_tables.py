"""No table of parameter ranges is written again anywhere in the source: the rules live in the
``param`` metadata of the parameter classes (a grep-level check, with a planted violation)."""

from __future__ import annotations

import re
from pathlib import Path

from jaxfdi.sim.params import param_rules

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "src" / "jaxfdi"
# the modules that hold the rules (the parameter dataclasses)
RULE_MODULES = {PACKAGE / "core" / f"{m}.py" for m in ("control", "observer", "detection", "diagnosis")}
NAMES = tuple(param_rules())


DUPLICATE_TABLE_NAMES = ("PARAM_RANGES", "PARAM_COUNTS", "INTEGER_PARAMS")
# a row of a range table: a parameter name bound to a tuple that starts with a flag, or with a
# bound followed by a flag (``kp=(0.0, True, None, "V/rad")``, ``"kp": (True, 0.0, ...)``)
ROW = re.compile(r"""["']?\b({names})\b["']?\s*[:=]\s*\(\s*(True|False|-?[\d.]+\s*,\s*(True|False))""".format(names="|".join(NAMES)))


def duplicated_rules(text: str, where: str) -> list[str]:
    found = [f"{where}: defines {n}" for n in DUPLICATE_TABLE_NAMES if re.search(rf"^{n}\s*=", text, re.M)]
    return found + [f"{where}:{i + 1}: a range row for {m.group(1)}" for i, line in enumerate(text.splitlines()) if (m := ROW.search(line))]


def test_no_range_table_is_written_outside_the_parameter_classes():
    problems = [v for p in sorted(PACKAGE.rglob("*.py")) if p not in RULE_MODULES for v in duplicated_rules(p.read_text(), str(p.relative_to(ROOT)))]
    assert not problems, "\n".join(problems)


def test_the_duplicate_checker_catches_planted_tables():
    planted = 'PARAM_RANGES = dict(\n    kp=(0.0, True, None, "V/rad"),\n)\nFACTORS = {"ki": (True, 0.0, INF, False, True, "V/rad/s", "")}\n'
    assert len(duplicated_rules(planted, "bad.py")) == 3, duplicated_rules(planted, "bad.py")
    assert not duplicated_rules("kp=(30.0, 30.0, 30.0)\nthreshold = None\n", "ok.py")
