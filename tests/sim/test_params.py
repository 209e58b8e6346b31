"""One source for every parameter's rules: the ``param`` metadata on the fields of ``PIGains``,
``ObserverGains``, ``DetectorSettings`` and ``DiagnosisSettings``.

``check_params``, ``with_values``, the sweep's ``PARAM_FACTORS`` and the table of docs/model.md
("Parameters and their ranges") all derive from it; no table of ranges is written again
anywhere in the source (a grep-level check, with a planted violation). ``Metrics`` is made of
the fields of ``FdiOutcome`` and ``SupervisorOutcome``. No simulation: numpy only.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxfdi
from jaxfdi import sweep
from jaxfdi._validation import PARAM_RULE, ParamRule, param, param_rule, param_rules_of
from jaxfdi.core.detection import FdiOutcome
from jaxfdi.sim.params import PARAM_CLASSES, PARAM_GROUPS, check_params, param_rules, param_table, with_values
from jaxfdi.sim.records import Metrics
from jaxfdi.sim.supervisor import SupervisorOutcome

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "jaxfdi"
# the modules that hold the rules (the parameter dataclasses)
RULE_MODULES = {PACKAGE / "core" / f"{m}.py" for m in ("control", "observer", "detection", "diagnosis")}
NAMES = tuple(param_rules())


def test_every_number_of_the_parameter_classes_has_its_rule():
    params = jaxfdi.default_params()
    rules = param_rules()
    for group, cls in PARAM_CLASSES.items():
        assert type(getattr(params, group)) is cls, group
        numbers = [f.name for f in dataclasses.fields(cls) if f.name not in ("model", "outputs")]  # a model and a set of names: no range
        assert list(param_rules_of(cls)) == numbers, (group, numbers)
        for name in numbers:
            assert rules[name].group == group and rules[name].name == name and rules[name].doc and rules[name].where == f"params.{group}.{name}"
            value = np.asarray(getattr(getattr(params, group), name))
            assert value.shape == ((3,) if rules[name].per_joint else ()), name
            assert (value.dtype.kind in "iu") == rules[name].integer, name
    assert PARAM_GROUPS == {k: r.group for k, r in rules.items()}
    assert param_rules() is not param_rules()  # a fresh dict: callers cannot change the rules


def test_rules_stay_pytree_data_fields():
    """``param`` metadata is not ``static``: the numbers remain leaves (traced, differentiable)."""
    params = jaxfdi.default_params()
    for group, cls in PARAM_CLASSES.items():
        group_params = getattr(params, group)
        leaves = jax.tree_util.tree_leaves(group_params)
        n_model = len(jax.tree_util.tree_leaves(params.observer.model)) if group == "observer" else 0
        assert len(leaves) == len(param_rules_of(cls)) + n_model, group
    assert all(PARAM_RULE in f.metadata and "static" not in f.metadata for cls in PARAM_CLASSES.values() for f in dataclasses.fields(cls) if param_rule(f))


def test_param_builds_a_field_whose_rule_reads_back():
    @dataclasses.dataclass(frozen=True)
    class Gains:
        g: float = param(lo=0.0, lo_open=True, unit="V", per_joint=True, doc="a gain", default=1.0)
        n: int = param(lo=2, integer=True, unit="samples", doc="a count", default=2)

    rules = param_rules_of(Gains)
    assert rules["g"] == ParamRule(lo=0.0, lo_open=True, unit="V", per_joint=True, doc="a gain")
    assert rules["g"].allowed == "(0, inf) V" and rules["n"].allowed == "integer >= 2 (samples)"
    assert Gains().g == 1.0
    with pytest.raises(ValueError, match=r"g must have shape \(3,\) \(one per joint\)"):
        rules["g"].check("g", np.ones(2), 3)
    with pytest.raises(ValueError, match=r"n must be an integer >= 2 \(samples\)"):
        rules["n"].check("n", np.int32(1))


def outside(rule: ParamRule) -> list:
    """Values just outside a rule's range (at an open bound, or one past a closed one)."""
    if rule.integer:
        return [np.int32(rule.lo - 1), np.float64(rule.lo + 1)]  # too small; not an integer
    bad = [rule.lo if rule.lo_open else rule.lo - 1.0]
    if np.isfinite(rule.hi):
        bad.append(rule.hi if rule.hi_open else rule.hi + 1.0)
    return bad


@pytest.mark.parametrize("name", NAMES)
def test_check_params_refuses_what_the_rule_refuses(name):
    rule = param_rules()[name]
    params = jaxfdi.default_params()
    group = getattr(params, rule.group)
    shape = np.shape(getattr(group, name))
    for bad in outside(rule):
        value = bad if rule.integer else np.full(shape, bad)
        refused = dataclasses.replace(params, **{rule.group: dataclasses.replace(group, **{name: value})})
        with pytest.raises(ValueError, match=re.escape(rule.where)) as err:
            check_params(refused)
        assert rule.allowed in str(err.value), str(err.value)
    inside = np.int32(rule.lo + 1) if rule.integer else (rule.lo + min(rule.hi, rule.lo + 2.0)) / 2
    out = with_values(params, **{name: inside})
    assert np.all(getattr(getattr(out, rule.group), name) == inside)


def test_the_sweep_params_are_the_simulator_rules():
    assert sweep.PARAM_FACTORS == param_rules()
    assert sweep.factor_rule("params", "ki").unit == "V/(rad s)" == param_rules()["k_i"].unit
    assert all(isinstance(r, ParamRule) for r in sweep.SCENARIO_FACTORS.values())


def docs_table() -> str:
    text = (ROOT / "docs" / "model.md").read_text()
    section = text.split("\n## Parameters and their ranges\n", 1)[1].split("\n## ", 1)[0]
    return "\n".join(line for line in section.splitlines() if line.startswith("|"))


def test_the_docs_table_is_the_metadata():
    assert docs_table() == param_table(), "docs/model.md 'Parameters and their ranges' is stale: paste jaxfdi.sim.params.param_table()"
    for name, rule in param_rules().items():
        assert f"| `{name}` |" in docs_table() and rule.allowed in docs_table()


# ------------------------------------------------------------------ no range table written twice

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


# ----------------------------------------------------------------------------------- Metrics


def test_metrics_is_made_of_the_two_outcomes():
    names = [f.name for part in (FdiOutcome, SupervisorOutcome) for f in dataclasses.fields(part)]
    assert [f.name for f in dataclasses.fields(Metrics)] == names and len(names) == 36
    fdi = FdiOutcome(**{f.name: np.full(2, i) for i, f in enumerate(dataclasses.fields(FdiOutcome))})
    sup = SupervisorOutcome(**{f.name: np.full(2, -i) for i, f in enumerate(dataclasses.fields(SupervisorOutcome))})
    m = Metrics.combine(fdi, sup)
    assert m.detected[0] == fdi.detected[0] and m.final_tip_error[0] == sup.final_tip_error[0]
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(np.array_equal, m.fdi, fdi))
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(np.array_equal, m.supervision, sup))
    assert len(jax.tree_util.tree_leaves(m)) == 36 and Metrics.__doc__ and jaxfdi.Metrics is Metrics
