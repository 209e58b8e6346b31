"""``jaxfdi._validation``: ``param`` builds a dataclass field whose rule reads back and checks values."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from jaxfdi._validation import ParamRule, param, param_rules_of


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
