"""The sweep file's schema: the keys each table allows and the factor tables, one
``ParamRule`` per factor (per joint or scalar, allowed range, unit, description).

The ``[params]`` factors are the simulator's parameters: ``PARAM_FACTORS`` is
``jaxfdi.sim.params.param_rules()``, read from the parameter dataclasses' field metadata, so
a sweep accepts exactly the values ``SimParams`` does.
"""

from __future__ import annotations

import math

from jaxfdi._validation import ParamRule
from jaxfdi.sim.params import param_rules

FORMAT = "jaxfdi-sweep-1"


INF = math.inf


# the [scenario] factors
SCENARIO_FACTORS = {
    "fault": ParamRule(lo=0.0, hi=1.0, hi_open=False, per_joint=True, doc="fault matrix diagonal k"),
    "onset": ParamRule(lo=0.0, hi=INF, hi_open=False, unit="s", doc="fault onset time t_f (inf: never)"),
    "onset_fraction": ParamRule(lo=0.0, hi=1.0, hi_open=False, doc="onset as a fraction of the move, from move_start"),
    "blocking_angle": ParamRule(lo=None, hi=None, hi_open=False, unit="rad", doc="angle every faulty joint is blocked at (fault from t = 0)"),
    "theta_start": ParamRule(lo=None, hi=None, hi_open=False, unit="rad", per_joint=True, doc="start configuration"),
    "theta_goal": ParamRule(lo=None, hi=None, hi_open=False, unit="rad", per_joint=True, doc="goal configuration"),
    "target_x": ParamRule(lo=-INF, lo_open=True, hi=INF, hi_open=True, unit="m", doc="tip target x (goal = exact IK nearest the start)"),
    "target_y": ParamRule(lo=-INF, lo_open=True, hi=INF, hi_open=True, unit="m", doc="tip target y"),
    "move_start": ParamRule(lo=0.0, hi=INF, hi_open=True, unit="s", doc="start of the minimum-jerk move"),
    "duration": ParamRule(lo=0.0, lo_open=True, hi=INF, hi_open=True, unit="s", doc="duration of the move"),
    "mismatch": ParamRule(lo=0.0, hi=0.9, hi_open=False, doc="relative plant/model mismatch (tau, gain ~ 1 + U(-m, m))"),
    "encoder_noise": ParamRule(lo=0.0, hi=INF, hi_open=True, unit="rad", doc="encoder noise std"),
    "gripper_noise": ParamRule(lo=0.0, hi=INF, hi_open=True, unit="m", doc="gripper sensor noise std"),
    "min_move": ParamRule(lo=0.0, hi=INF, hi_open=True, unit="rad", doc="least motion of every joint for random goals"),
    "payload": ParamRule(lo=0.0, hi=INF, hi_open=True, unit="kg", doc="point mass at the tip (sweep.plant = 'rigid')"),
    "gravity": ParamRule(lo=0.0, hi=INF, hi_open=True, unit="m/s^2", doc="gravity along -y (sweep.plant = 'rigid'; 0: a horizontal table)"),
    # the fault model of section 5 (last: their draws come after those of the factors above)
    "stagger": ParamRule(lo=0.0, hi=INF, hi_open=True, unit="s", per_joint=True, doc="each joint's actuator fault starts this long after the onset"),
    "clear_after": ParamRule(
        lo=0.0, lo_open=True, hi=INF, hi_open=False, unit="s", per_joint=True, doc="each joint's fault clears this long after its start (inf: never)"
    ),
    "ramp": ParamRule(lo=0.0, hi=INF, hi_open=True, unit="s", per_joint=True, doc="incipient fault: k grows from 0 over this time (0: abrupt)"),
    "mix": ParamRule(lo=0.0, hi=1.0, hi_open=False, doc="reading of partial faults: 0 sticking, 1 mix (eq. 10)"),
    "encoder_bias": ParamRule(lo=-INF, lo_open=True, hi=INF, hi_open=True, unit="rad", per_joint=True, doc="encoder bias from the sensor onset"),
    "encoder_drift": ParamRule(lo=-INF, lo_open=True, hi=INF, hi_open=True, unit="rad/s", per_joint=True, doc="encoder drift rate from the sensor onset"),
    "encoder_stuck": ParamRule(lo=0.0, hi=1.0, hi_open=False, per_joint=True, doc="1: the encoder reading freezes at the sensor onset"),
    "sensor_onset": ParamRule(lo=0.0, hi=INF, hi_open=False, unit="s", doc="onset of the sensor faults (inf: never; default: the actuator onset)"),
    "sensor_onset_fraction": ParamRule(lo=0.0, hi=1.0, hi_open=False, doc="sensor onset as a fraction of the move, from move_start"),
    "gripper_bias_x": ParamRule(lo=-INF, lo_open=True, hi=INF, hi_open=True, unit="m", doc="gripper sensor bias x from the sensor onset"),
    "gripper_bias_y": ParamRule(lo=-INF, lo_open=True, hi=INF, hi_open=True, unit="m", doc="gripper sensor bias y from the sensor onset"),
}


# the [params] factors: every number of SimParams but dt, with the simulator's own rules
PARAM_FACTORS = param_rules()


# 0/1 switches: fixed or a grid, never a uniform draw
BINARY_FACTORS = {"mix", "encoder_stuck"}


# the sensor-fault factors (sensor_onset and sensor_onset_fraction time them)
SENSOR_FACTORS = ("encoder_bias", "encoder_drift", "encoder_stuck", "gripper_bias_x", "gripper_bias_y")


# factors that only the rigid plant has (their defaults: no payload, the vertical plane)
RIGID_FACTORS = {"payload": 0.0, "gravity": 9.81}


SCENARIO_DEFAULTS = {
    "fault": "all",
    "onset_fraction": {"low": 0.1, "high": 0.8},
    "move_start": 0.1,
    "duration": {"low": 1.0, "high": 2.0},
    "mismatch": 0.05,
    "encoder_noise": 2e-4,
    "gripper_noise": 1e-3,
    "min_move": 0.2,
}


FIXED_ONLY = {"min_move"}


SWEEP_KEYS = {"name", "kind", "seed", "samples", "steps", "chunk_size", "dtype", "dt", "params_file", "description", "plant", "model", "outputs", "generator"}


OUTPUT_KEYS = {"scenario_csv", "plots"}


ARM_KEYS = {"lengths", "lower", "upper"}


PLOT_KEYS = {"kind", "x", "y", "group", "facet", "title", "file", "logx", "logy"}


TOP_KEYS = {"sweep", "arm", "scenario", "params", "supervisor", "outputs", "plot", "zone_area", "reach_map"}


SUPERVISOR_KEYS = {"speed", "min_duration", "rigid_min_duration", "probe", "probe_period", "ambiguous", "period", "slots", "inline"}


KINDS = ("simulate", "zone_area", "reach_map")


def factor_rule(section: str, name: str) -> ParamRule:
    """The rule of factor ``name`` of ``section`` (``"scenario"`` or ``"params"``)."""
    return (SCENARIO_FACTORS if section == "scenario" else PARAM_FACTORS)[name]
