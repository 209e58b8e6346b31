"""``jaxfdi.sweep.schema``: the sweep's parameter factors are the simulator's parameter rules."""

from __future__ import annotations

from jaxfdi import sweep
from jaxfdi._validation import ParamRule
from jaxfdi.sim.params import param_rules


def test_the_sweep_params_are_the_simulator_rules():
    assert sweep.PARAM_FACTORS == param_rules()
    assert sweep.factor_rule("params", "ki").unit == "V/(rad s)" == param_rules()["k_i"].unit
    assert all(isinstance(r, ParamRule) for r in sweep.SCENARIO_FACTORS.values())
