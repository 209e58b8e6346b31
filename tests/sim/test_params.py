"""One source for every parameter's rules (``jaxfdi.sim.params``): the ``param`` metadata on the
fields of ``PIGains``, ``ObserverGains``, ``DetectorSettings`` and ``DiagnosisSettings``;
``check_params`` and ``with_values`` derive from it. No simulation: numpy only."""

from __future__ import annotations

import dataclasses
import re

import jax
import numpy as np
import pytest

import jaxfdi
from jaxfdi._validation import PARAM_RULE, ParamRule, param_rule, param_rules_of
from jaxfdi.sim.params import PARAM_CLASSES, PARAM_GROUPS, check_params, param_rules, with_values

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


def test_with_values_changes_only_the_named_fields():
    p = jaxfdi.default_params()
    q = with_values(p, k_r=5.0, hold=7, effort_pole=0.9)
    assert q.observer.k_r.tolist() == [5.0, 5.0, 5.0] and q.observer.k_r.dtype == np.float64
    assert int(q.detector.hold) == 7 and float(q.detector.effort_pole) == 0.9
    np.testing.assert_array_equal(q.observer.k_i, p.observer.k_i)
    np.testing.assert_array_equal(q.controller.kp, p.controller.kp)
    assert q == dataclasses.replace(q)  # still a frozen dataclass
    with pytest.raises(ValueError, match="unknown parameter 'k_x'"):
        with_values(p, k_x=1.0)
    r = jaxfdi.default_params(k_r=5.0, hold=7, effort_pole=0.9)
    for a, b in zip(jax.tree_util.tree_leaves(q), jax.tree_util.tree_leaves(r)):
        np.testing.assert_array_equal(a, b)
