"""The ``[scenario]`` and ``[params]`` tables of a sweep file parsed into ``Factor``\\ s: fixed
values, grids (``{values = [...]}``, ``{start, stop, num}``, a list) and uniform random
ranges (``{low, high}``), each checked against its ``ParamRule`` (``jaxfdi.sweep.schema``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxfdi._validation import ParamRule, check_positive_int, check_range
from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import all_fault_matrices, fault_label
from jaxfdi.sweep.schema import BINARY_FACTORS, FIXED_ONLY, PARAM_FACTORS, RIGID_FACTORS, SCENARIO_DEFAULTS, SCENARIO_FACTORS, SENSOR_FACTORS


@dataclasses.dataclass(frozen=True)
class Factor:
    """One swept or fixed quantity.

    Attributes:
      section: ``"scenario"`` or ``"params"``.
      name: the key inside the section.
      kind: ``"fixed"``, ``"grid"`` or ``"random"``.
      per_joint: one value per joint (d = J) or a scalar (d = 1).
      values: fixed: (d,) value; grid: (n, d) axis values.
      low, high: random: (d,) bounds of the uniform draw.
    """

    section: str
    name: str
    kind: str
    per_joint: bool
    values: np.ndarray | None = None
    low: np.ndarray | None = None
    high: np.ndarray | None = None

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}"

    def label(self, i: int) -> str:
        """Human text of grid value ``i``."""
        v = self.values[i]
        if self.name == "fault":
            return fault_label(v)
        if self.per_joint:
            return "(" + ", ".join(f"{x:g}" for x in v) + ")"
        return f"{v[0]:g}"


def check_keys(where: str, table, allowed) -> None:
    """``table`` is a TOML table whose keys are all in ``allowed`` (``ValueError`` naming the
    first unknown key of ``[where]`` and the allowed ones)."""
    if not isinstance(table, dict):
        raise ValueError(f"'{where}' must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ValueError(f"unknown key '{where + '.' if where else ''}{unknown[0]}'; allowed keys of [{where or 'top level'}]: {', '.join(sorted(allowed))}")


def numbers(key: str, value, d: int) -> np.ndarray:
    """A scalar or a d-vector as a (d,) float array."""
    if isinstance(value, bool) or isinstance(value, (str, dict)):
        raise ValueError(f"{key} must be a number" + (f" or a list of {d} numbers" if d > 1 else "") + f", got {value!r}")
    try:
        arr = np.asarray(value, np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{key} must be numeric, got {value!r}") from exc
    if arr.ndim == 0:
        return np.full(d, float(arr))
    if arr.shape != (d,):
        raise ValueError(f"{key} must be a number or a list of {d} numbers, got shape {arr.shape}")
    return arr


def parse_factor(section: str, name: str, raw, rule: ParamRule, n_joints: int, arm: Arm) -> Factor:
    """One factor of ``[section]`` from its TOML value ``raw``, checked against ``rule`` (and,
    for angles, the joint limits of ``arm``): fixed, grid or random."""
    key = f"{section}.{name}"
    d = n_joints if rule.per_joint else 1
    if name == "fault" and raw == "all":
        return Factor(section, name, "grid", True, values=all_fault_matrices(n_joints))
    if isinstance(raw, dict):
        grid = "values" in raw or any(k in raw for k in ("start", "stop", "num"))
        if not grid and ("low" in raw or "high" in raw):
            return _random_factor(section, name, raw, rule, d, arm)
        values, kind = _table_grid(key, raw, d), "grid"
    elif isinstance(raw, list) and not rule.per_joint:
        if not raw:
            raise ValueError(f"{key} grid list must not be empty")
        values, kind = np.stack([numbers(f"{key}[{i}]", v, 1) for i, v in enumerate(raw)]), "grid"
    elif isinstance(raw, list) and raw and all(isinstance(v, list) for v in raw):
        values, kind = np.stack([numbers(f"{key}[{i}]", v, d) for i, v in enumerate(raw)]), "grid"
    else:
        values, kind = numbers(key, raw, d)[None], "fixed"
    if kind == "grid" and name in FIXED_ONLY:
        raise ValueError(f"{key} can only be fixed (a number), not a grid")
    if section == "params" and rule.integer and np.any(values != np.round(values)):
        raise ValueError(f"{key} must be an integer number of samples, got {values.ravel().tolist()}")
    check_factor_values(key, name, values, rule, arm)
    if name in BINARY_FACTORS and np.any((values != 0) & (values != 1)):
        raise ValueError(f"{key} must be 0 or 1, got {values.ravel().tolist()}")
    if kind == "fixed":
        return Factor(section, name, "fixed", rule.per_joint, values=values[0])
    return Factor(section, name, "grid", rule.per_joint, values=values)


def _table_grid(key: str, raw: dict, d: int) -> np.ndarray:
    """The (n, d) values of a grid table: ``{values = [...]}`` or ``{start, stop, num[, log]}``."""
    if "values" in raw:
        check_keys(key, raw, {"values"})
        vals = raw["values"]
        if not isinstance(vals, list) or not vals:
            raise ValueError(f"{key}.values must be a non-empty list")
        return np.stack([numbers(f"{key}.values[{i}]", v, d) for i, v in enumerate(vals)])
    if not ("start" in raw or "stop" in raw or "num" in raw):
        raise ValueError(f"{key} table must be {{values = [...]}}, {{start, stop, num}} or {{low, high}}, got keys {sorted(raw)}")
    check_keys(key, raw, {"start", "stop", "num", "log"})
    for k in ("start", "stop", "num"):
        if k not in raw:
            raise ValueError(f"{key} grid needs 'start', 'stop' and 'num'; '{key}.{k}' is missing")
    num = check_positive_int(f"{key}.num", raw["num"])
    a = numbers(f"{key}.start", raw["start"], d)
    b = numbers(f"{key}.stop", raw["stop"], d)
    log = raw.get("log", False)
    if not isinstance(log, bool):
        raise ValueError(f"{key}.log must be true or false, got {log!r}")
    if not log:
        return np.linspace(a, b, num)
    if np.any(a <= 0) or np.any(b <= 0):
        raise ValueError(f"{key}: a log grid needs start > 0 and stop > 0, got {raw['start']!r}, {raw['stop']!r}")
    return np.exp(np.linspace(np.log(a), np.log(b), num))


def _random_factor(section: str, name: str, raw: dict, rule: ParamRule, d: int, arm: Arm) -> Factor:
    """A ``{low, high}`` table: a uniform draw per scenario (scenario factors only)."""
    key = f"{section}.{name}"
    check_keys(key, raw, {"low", "high"})
    if section == "params":
        raise ValueError(f"{key}: params are shared by every scenario of a chunk and cannot be random; use a grid ({{values = [...]}} or {{start, stop, num}})")
    for k in ("low", "high"):
        if k not in raw:
            raise ValueError(f"{key} random range needs 'low' and 'high'; '{key}.{k}' is missing")
    if name in BINARY_FACTORS:
        raise ValueError(f"{key} is a 0/1 switch: give 0, 1 or a grid of them ([0, 1]), not a random range")
    low = numbers(f"{key}.low", raw["low"], d)
    high = numbers(f"{key}.high", raw["high"], d)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"{key}: a random range needs finite low and high, got {raw['low']!r}, {raw['high']!r}")
    if np.any(low > high):
        raise ValueError(f"{key}: impossible range, low {raw['low']!r} > high {raw['high']!r}")
    check_factor_values(key, name, np.stack([low, high]), rule, arm)
    return Factor(section, name, "random", rule.per_joint, low=low, high=high)


def check_factor_values(key: str, name: str, values: np.ndarray, rule: ParamRule, arm: Arm) -> None:
    """Values (n, d) of factor ``key`` inside ``rule``'s range; start and goal angles inside the
    joint limits of ``arm`` (a blocking angle is checked once the fault factor is known)."""
    if name in ("theta_start", "theta_goal"):
        lo, hi = np.asarray(arm.lower), np.asarray(arm.upper)
        bad = (values < lo - 1e-12) | (values > hi + 1e-12)
        if np.any(bad):
            r, j = np.argwhere(bad)[0]
            raise ValueError(f"{key}: joint {j + 1} angle {values[r, j]:g} rad is outside its limits [{lo[j]:g}, {hi[j]:g}] rad")
        return
    if name == "blocking_angle":
        return  # checked against the faulty joints' limits once the fault factor is known
    rule.check_range(key, values)


def parse_factors(config: dict, arm: Arm, plant: str = "servo") -> dict[str, Factor]:
    """``[scenario]`` (with the defaults of the factors not given) and ``[params]``, as
    ``"section.name"`` -> ``Factor`` in file order (the defaults after the given ones)."""
    scen_cfg = config.get("scenario", {})
    check_keys("scenario", scen_cfg, SCENARIO_FACTORS)
    check_conflicts(scen_cfg)
    rigid_only = sorted(set(scen_cfg) & set(RIGID_FACTORS))
    if plant != "rigid" and rigid_only:
        raise ValueError(f"scenario.{rigid_only[0]} needs the coupled arm: set sweep.plant = 'rigid'")
    merged = dict(scen_cfg)
    for k, v in (SCENARIO_DEFAULTS | (RIGID_FACTORS if plant == "rigid" else {})).items():
        if k == "onset_fraction" and ("onset" in scen_cfg or "blocking_angle" in scen_cfg):
            continue
        merged.setdefault(k, v)
    factors = {}
    for k, v in merged.items():  # file order first, then the defaults
        factors[f"scenario.{k}"] = parse_factor("scenario", k, v, SCENARIO_FACTORS[k], arm.n_joints, arm)
    par_cfg = config.get("params", {})
    check_keys("params", par_cfg, PARAM_FACTORS)
    for k, v in par_cfg.items():
        factors[f"params.{k}"] = parse_factor("params", k, v, PARAM_FACTORS[k], arm.n_joints, arm)
    if "scenario.blocking_angle" in factors:
        check_blocking(factors, arm)
    return factors


def check_conflicts(cfg: dict) -> None:
    """Scenario keys that set the same thing (onset, goal, sensor onset) are not both given."""
    groups = [("onset", "onset_fraction", "blocking_angle"), ("theta_goal", "target_x"), ("sensor_onset", "sensor_onset_fraction")]
    for group in groups:
        given = [k for k in group if k in cfg]
        if len(given) > 1:
            raise ValueError(f"scenario.{given[0]} and scenario.{given[1]} both set the same thing; give only one of {', '.join(group)}")
    if ("target_x" in cfg) != ("target_y" in cfg):
        raise ValueError("scenario.target_x and scenario.target_y must be given together")
    if "theta_goal" in cfg and "target_y" in cfg:
        raise ValueError("scenario.theta_goal and scenario.target_y both set the goal; give only one")
    if "blocking_angle" in cfg and "theta_start" in cfg:
        raise ValueError("scenario.blocking_angle sets the start angle of the faulty joints; it cannot be combined with scenario.theta_start")
    for k in ("sensor_onset", "sensor_onset_fraction"):
        if k in cfg and not any(s in cfg for s in SENSOR_FACTORS):
            raise ValueError(f"scenario.{k} times the sensor faults; give one of {', '.join('scenario.' + s for s in SENSOR_FACTORS)} too")


def check_blocking(factors: dict, arm: Arm) -> None:
    """``scenario.blocking_angle`` needs a faulty joint and lies within the limits of every one."""
    f = factors["scenario.fault"]
    faults = f.values if f.kind == "grid" else (f.values[None] if f.kind == "fixed" else np.stack([f.high]))
    faulty = np.any(np.asarray(faults) > 0, axis=0)
    if not np.any(faulty):
        raise ValueError("scenario.blocking_angle needs a fault with some k > 0 in scenario.fault")
    lo = float(np.max(np.asarray(arm.lower)[faulty]))
    hi = float(np.min(np.asarray(arm.upper)[faulty]))
    b = factors["scenario.blocking_angle"]
    vals = b.values if b.kind != "random" else np.stack([b.low, b.high])
    check_range("scenario.blocking_angle", vals, lo, hi, unit="rad (limits of the faulty joints)")
