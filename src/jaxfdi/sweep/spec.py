"""The sweep spec: a TOML file (README, "Parameter sweeps") parsed and checked into a
``SweepSpec`` of fixed, grid and random factors, before anything runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from pathlib import Path

import numpy as np

from jaxfdi import io
from jaxfdi._validation import check_memory, check_positive_int, check_range, check_seed
from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import all_fault_matrices, fault_label
from jaxfdi.core.plant import DEFAULT_DT
from jaxfdi.sim.generators import check_generator_name
from jaxfdi.sim.plants import PLANTS
from jaxfdi.sim.run import MAX_STEPS, memory_needed
from jaxfdi.sim.types import PARAM_COUNTS, PARAM_RANGES, check_outputs, default_params, with_outputs, with_values

FORMAT = "jaxfdi-sweep-1"


INF = math.inf


# name: (per_joint, lo, hi, lo_open, hi_open, unit, description)
SCENARIO_FACTORS = {
    "fault": (True, 0.0, 1.0, False, False, "", "fault matrix diagonal k"),
    "onset": (False, 0.0, INF, False, False, "s", "fault onset time t_f (inf: never)"),
    "onset_fraction": (False, 0.0, 1.0, False, False, "", "onset as a fraction of the move, from move_start"),
    "blocking_angle": (False, None, None, False, False, "rad", "angle every faulty joint is blocked at (fault from t = 0)"),
    "theta_start": (True, None, None, False, False, "rad", "start configuration"),
    "theta_goal": (True, None, None, False, False, "rad", "goal configuration"),
    "target_x": (False, -INF, INF, True, True, "m", "tip target x (goal = exact IK nearest the start)"),
    "target_y": (False, -INF, INF, True, True, "m", "tip target y"),
    "move_start": (False, 0.0, INF, False, True, "s", "start of the minimum-jerk move"),
    "duration": (False, 0.0, INF, True, True, "s", "duration of the move"),
    "mismatch": (False, 0.0, 0.9, False, False, "", "relative plant/model mismatch (tau, gain ~ 1 + U(-m, m))"),
    "encoder_noise": (False, 0.0, INF, False, True, "rad", "encoder noise std"),
    "gripper_noise": (False, 0.0, INF, False, True, "m", "gripper sensor noise std"),
    "min_move": (False, 0.0, INF, False, True, "rad", "least motion of every joint for random goals"),
    "payload": (False, 0.0, INF, False, True, "kg", "point mass at the tip (sweep.plant = 'rigid')"),
    "gravity": (False, 0.0, INF, False, True, "m/s^2", "gravity along -y (sweep.plant = 'rigid'; 0: a horizontal table)"),
    # the fault model of section 5 (last: their draws come after those of the factors above)
    "stagger": (True, 0.0, INF, False, True, "s", "each joint's actuator fault starts this long after the onset"),
    "clear_after": (True, 0.0, INF, True, False, "s", "each joint's fault clears this long after its start (inf: never)"),
    "ramp": (True, 0.0, INF, False, True, "s", "incipient fault: k grows from 0 over this time (0: abrupt)"),
    "mix": (False, 0.0, 1.0, False, False, "", "reading of partial faults: 0 sticking, 1 mix (eq. 10)"),
    "encoder_bias": (True, -INF, INF, True, True, "rad", "encoder bias from the sensor onset"),
    "encoder_drift": (True, -INF, INF, True, True, "rad/s", "encoder drift rate from the sensor onset"),
    "encoder_stuck": (True, 0.0, 1.0, False, False, "", "1: the encoder reading freezes at the sensor onset"),
    "sensor_onset": (False, 0.0, INF, False, False, "s", "onset of the sensor faults (inf: never; default: the actuator onset)"),
    "sensor_onset_fraction": (False, 0.0, 1.0, False, False, "", "sensor onset as a fraction of the move, from move_start"),
    "gripper_bias_x": (False, -INF, INF, True, True, "m", "gripper sensor bias x from the sensor onset"),
    "gripper_bias_y": (False, -INF, INF, True, True, "m", "gripper sensor bias y from the sensor onset"),
}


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


def _diagnosis_bounds(name: str, description: str) -> tuple:
    """A ``PARAM_FACTORS`` row from ``jaxfdi.sim.types.PARAM_RANGES`` (or ``PARAM_COUNTS``: integers)."""
    if name in PARAM_COUNTS:
        return (False, PARAM_COUNTS[name], INF, False, True, "samples", description)
    lo, lo_open, hi, unit = PARAM_RANGES[name]
    return (False, lo, INF if hi is None else hi, lo_open, True, unit, description)


PARAM_FACTORS = {
    "kp": (True, 0.0, INF, True, True, "V/rad", "PI proportional gain"),
    "ki": (True, 0.0, INF, False, True, "V/rad/s", "PI integral gain"),
    "u_max": (True, 0.0, INF, True, True, "V", "command saturation"),
    "k_r": (True, 0.0, INF, True, True, "V/rad", "observer gain K_R"),
    "k_i": (True, 0.0, INF, False, True, "V/(rad s)", "observer gain K_I"),
    "threshold": (True, 0.0, INF, True, True, "V", "alarm threshold h"),
    "hold": (False, 1, INF, False, True, "samples", "consecutive samples above h (integer)"),
    "smoothing": (False, 0.0, 1.0, False, True, "", "statistic smoothing"),
    "effort_gain": (True, 0.0, 1.0, False, True, "", "adaptive threshold gain a (V per V of command)"),
    "effort_pole": (False, 0.0, 1.0, False, True, "", "pole of the command low-pass of the adaptive threshold"),
    "drive_level": (False, 0.0, INF, True, True, "V", "drive level for k_hat"),
    # the diagnosis (jaxfdi.core.diagnosis), with the ranges jaxfdi.sim.types checks
    "gripper_threshold": _diagnosis_bounds("gripper_threshold", "alarm level of the gripper residual |r_g|"),
    "window": _diagnosis_bounds("window", "samples of r_g fitted after its alarm (integer)"),
    "wait": _diagnosis_bounds("wait", "samples after an x_c1 alarm in which an r_g alarm makes it an encoder fault (integer)"),
    "fit_margin": _diagnosis_bounds("fit_margin", "how much better the best diagnosis hypothesis must fit than the runner-up"),
}


# integer params (samples)
INTEGER_PARAMS = ("hold", "window", "wait")


SWEEP_KEYS = {"name", "kind", "seed", "samples", "steps", "chunk_size", "dtype", "dt", "params_file", "description", "plant", "model", "outputs", "generator"}


OUTPUT_KEYS = {"scenario_csv", "plots"}


ARM_KEYS = {"lengths", "lower", "upper"}


PLOT_KEYS = {"kind", "x", "y", "group", "facet", "title", "file", "logx", "logy"}


TOP_KEYS = {"sweep", "arm", "scenario", "params", "supervisor", "outputs", "plot", "zone_area", "reach_map"}


SUPERVISOR_KEYS = {"speed", "min_duration", "period", "slots"}


RECOVER_TOL = 5e-3  # m: a faulty run "recovers" when it ends this close to the target with no alarm


KINDS = ("simulate", "zone_area", "reach_map")


SUMMARY_COLUMNS = (
    "n",
    "faulty",
    "undetectable",
    "marginal",
    "n_detectable",
    "marginal_detection_rate",
    "detection_rate",
    "delay_mean_ms",
    "delay_sem_ms",
    "delay_p50_ms",
    "delay_p95_ms",
    "isolation_accuracy",
    "isolation_delay_mean_ms",
    "false_alarm_rate",
    "missed_rate",
    "final_tip_error_mean_m",
    "target_reachable_rate",
    "replanned_rate",
    "alarm_rate",
    "alarm_correct_rate",
    "recovered_rate",
    "optimal_error_mean_m",
    "excess_error_mean_m",
    "diagnosis_accuracy",
    "ambiguous_rate",
    "diagnosis_time_mean_ms",
)


@dataclasses.dataclass(frozen=True)
class Factor:
    """One swept or fixed quantity.

    Attributes:
      section: ``"scenario"`` or ``"params"``.
      name: the key inside the section.
      kind: ``"fixed"``, ``"grid"`` or ``"random"``.
      values: fixed: (d,) value (d = J for per-joint factors, else 1); grid: (n, d) axis values.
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


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated sweep (see the module docstring).

    ``axes`` are the grid factors in file order, scenario axes first; ``n_cells`` =
    ``n_param_cells * n_scenario_cells``; ``n_scenarios = n_cells * samples``.
    """

    name: str
    kind: str
    seed: int
    samples: int
    steps: int
    chunk_size: int
    dtype: str
    dt: float
    arm: Arm
    params_file: str | None
    plant: str  # "servo" or "rigid": the real joints
    model: str  # "servo" or "rigid": the observer's nominal model (ignored with a params file)
    factors: dict  # key -> Factor
    plots: tuple
    outputs: dict
    extra: dict  # kind-specific tables (zone_area, reach_map)
    supervisor: dict | None  # Supervisor fields, or None: plain FDI without re-planning
    config_hash: str
    config: dict
    fdi_outputs: tuple | None = None  # sweep.outputs: the outputs the FDI structure uses (None: every encoder)
    generator: str = "observer"  # sweep.generator: the residual generator, at its defaults (ignored with a params file)

    @property
    def scenario_axes(self) -> list:
        return [f for f in self.factors.values() if f.section == "scenario" and f.kind == "grid"]

    @property
    def param_axes(self) -> list:
        return [f for f in self.factors.values() if f.section == "params" and f.kind == "grid"]

    @property
    def axes(self) -> list:
        return self.scenario_axes + self.param_axes

    @property
    def n_scenario_cells(self) -> int:
        return int(np.prod([len(f.values) for f in self.scenario_axes], dtype=np.int64))

    @property
    def n_param_cells(self) -> int:
        return int(np.prod([len(f.values) for f in self.param_axes], dtype=np.int64))

    @property
    def n_cells(self) -> int:
        return self.n_scenario_cells * self.n_param_cells

    @property
    def per_param_cell(self) -> int:
        return self.n_scenario_cells * self.samples

    @property
    def n_scenarios(self) -> int:
        return self.n_cells * self.samples

    @property
    def chunks_per_param_cell(self) -> int:
        return -(-self.per_param_cell // self.chunk_size)

    @property
    def n_chunks(self) -> int:
        return self.n_param_cells * self.chunks_per_param_cell


def _check_keys(where: str, table, allowed) -> None:
    if not isinstance(table, dict):
        raise ValueError(f"'{where}' must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ValueError(f"unknown key '{where + '.' if where else ''}{unknown[0]}'; allowed keys of [{where or 'top level'}]: {', '.join(sorted(allowed))}")


def _numbers(key, value, d):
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


def _range_check(key, arr, bounds):
    """``check_range`` with the bounds of a factor table row."""
    _, lo, hi, lo_open, hi_open, unit, _ = bounds
    check_range(key, arr, lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit)


def _parse_factor(section, name, raw, bounds, n_joints, arm) -> Factor:
    key = f"{section}.{name}"
    per_joint = bounds[0]
    d = n_joints if per_joint else 1
    if name == "fault" and raw == "all":
        return Factor(section, name, "grid", True, values=all_fault_matrices(n_joints))
    if isinstance(raw, dict):
        if "values" in raw:
            _check_keys(key, raw, {"values"})
            vals = raw["values"]
            if not isinstance(vals, list) or not vals:
                raise ValueError(f"{key}.values must be a non-empty list")
            values = np.stack([_numbers(f"{key}.values[{i}]", v, d) for i, v in enumerate(vals)])
            kind = "grid"
        elif "start" in raw or "stop" in raw or "num" in raw:
            _check_keys(key, raw, {"start", "stop", "num", "log"})
            for k in ("start", "stop", "num"):
                if k not in raw:
                    raise ValueError(f"{key} grid needs 'start', 'stop' and 'num'; '{key}.{k}' is missing")
            num = check_positive_int(f"{key}.num", raw["num"])
            a = _numbers(f"{key}.start", raw["start"], d)
            b = _numbers(f"{key}.stop", raw["stop"], d)
            log = raw.get("log", False)
            if not isinstance(log, bool):
                raise ValueError(f"{key}.log must be true or false, got {log!r}")
            if log:
                if np.any(a <= 0) or np.any(b <= 0):
                    raise ValueError(f"{key}: a log grid needs start > 0 and stop > 0, got {raw['start']!r}, {raw['stop']!r}")
                values = np.exp(np.linspace(np.log(a), np.log(b), num))
            else:
                values = np.linspace(a, b, num)
            kind = "grid"
        elif "low" in raw or "high" in raw:
            _check_keys(key, raw, {"low", "high"})
            if section == "params":
                raise ValueError(
                    f"{key}: params are shared by every scenario of a chunk and cannot be random; use a grid ({{values = [...]}} or {{start, stop, num}})"
                )
            for k in ("low", "high"):
                if k not in raw:
                    raise ValueError(f"{key} random range needs 'low' and 'high'; '{key}.{k}' is missing")
            if name in BINARY_FACTORS:
                raise ValueError(f"{key} is a 0/1 switch: give 0, 1 or a grid of them ([0, 1]), not a random range")
            low = _numbers(f"{key}.low", raw["low"], d)
            high = _numbers(f"{key}.high", raw["high"], d)
            if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
                raise ValueError(f"{key}: a random range needs finite low and high, got {raw['low']!r}, {raw['high']!r}")
            if np.any(low > high):
                raise ValueError(f"{key}: impossible range, low {raw['low']!r} > high {raw['high']!r}")
            _check_factor_values(key, name, np.stack([low, high]), bounds, arm)
            return Factor(section, name, "random", per_joint, low=low, high=high)
        else:
            raise ValueError(f"{key} table must be {{values = [...]}}, {{start, stop, num}} or {{low, high}}, got keys {sorted(raw)}")
    elif isinstance(raw, list) and not per_joint:
        if not raw:
            raise ValueError(f"{key} grid list must not be empty")
        values = np.stack([_numbers(f"{key}[{i}]", v, 1) for i, v in enumerate(raw)])
        kind = "grid"
    elif isinstance(raw, list) and raw and all(isinstance(v, list) for v in raw):
        values = np.stack([_numbers(f"{key}[{i}]", v, d) for i, v in enumerate(raw)])
        kind = "grid"
    else:
        values = _numbers(key, raw, d)[None]
        kind = "fixed"
    if kind == "grid" and name in FIXED_ONLY:
        raise ValueError(f"{key} can only be fixed (a number), not a grid")
    if section == "params" and name in INTEGER_PARAMS and np.any(values != np.round(values)):
        raise ValueError(f"{key} must be an integer number of samples, got {values.ravel().tolist()}")
    _check_factor_values(key, name, values, bounds, arm)
    if name in BINARY_FACTORS and np.any((values != 0) & (values != 1)):
        raise ValueError(f"{key} must be 0 or 1, got {values.ravel().tolist()}")
    if kind == "fixed":
        return Factor(section, name, "fixed", per_joint, values=values[0])
    return Factor(section, name, "grid", per_joint, values=values)


def _check_factor_values(key, name, values, bounds, arm):
    if name in ("theta_start", "theta_goal"):
        lo, hi = np.asarray(arm.lower), np.asarray(arm.upper)
        bad = (values < lo - 1e-12) | (values > hi + 1e-12)
        if np.any(bad):
            r, j = np.argwhere(bad)[0]
            raise ValueError(f"{key}: joint {j + 1} angle {values[r, j]:g} rad is outside its limits [{lo[j]:g}, {hi[j]:g}] rad")
        return
    if name == "blocking_angle":
        return  # checked against the faulty joints' limits once the fault factor is known
    _range_check(key, values, bounds)


def _load_toml(path_or_text) -> tuple[dict, str]:
    if isinstance(path_or_text, dict):
        return path_or_text, "<dict>"
    text = io.read_text(path_or_text, "sweep file")
    try:
        return tomllib.loads(text), str(path_or_text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"sweep file {path_or_text} is not valid TOML: {exc}") from exc


def config_hash(config: dict, params_text: str | None = None) -> str:
    """sha256 of the canonical JSON of a parsed config (and of its params file's text)."""
    blob = json.dumps(dict(format=FORMAT, config=config, params_file=params_text), sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def load_sweep(source, *, base_dir=None) -> SweepSpec:
    """Parses and validates a sweep: a TOML path, or an already parsed ``dict``.

    Every unknown key and impossible value raises ``ValueError`` naming the key and the
    allowed range, before anything is simulated. ``base_dir`` resolves a relative
    ``sweep.params_file`` (default: the TOML file's folder).
    """
    config, where = _load_toml(source)
    if base_dir is None:
        base_dir = Path(where).parent if where != "<dict>" else Path.cwd()
    _check_keys("", config, TOP_KEYS)
    head = _parse_sweep_table(config.get("sweep", {}), where, base_dir)
    kind = head["kind"]
    arm_cfg = config.get("arm", {})
    _check_keys("arm", arm_cfg, ARM_KEYS)
    arm = Arm(**{k: np.asarray(v, np.float64) for k, v in arm_cfg.items()}) if arm_cfg else Arm()
    fdi_outputs = _parse_outputs(head.pop("outputs"), kind, arm.n_joints)
    outputs = config.get("outputs", {})
    _check_keys("outputs", outputs, OUTPUT_KEYS)
    for k in OUTPUT_KEYS:
        if k in outputs and not isinstance(outputs[k], bool):
            raise ValueError(f"outputs.{k} must be true or false, got {outputs[k]!r}")
    factors, extra = {}, {}
    if kind == "simulate":
        for section in ("zone_area", "reach_map"):
            if section in config:
                raise ValueError(f"[{section}] belongs to sweep.kind = '{section}', not '{kind}'")
        factors = _parse_factors(config, arm, head["plant"])
    else:
        for section in ("scenario", "params", "supervisor"):
            if section in config:
                raise ValueError(f"[{section}] is for sweep.kind = 'simulate'; a '{kind}' sweep is purely kinematic")
        extra = _parse_kinematic(kind, config.get(kind, {}), arm)
    params_text = head.pop("params_text")
    spec = SweepSpec(
        **head,
        arm=arm,
        factors=factors,
        plots=tuple(_parse_plot(i, p, factors, kind) for i, p in enumerate(config.get("plot", []))),
        outputs=dict(dict(scenario_csv=True, plots=True), **outputs),
        extra=extra,
        supervisor=_parse_supervisor(config["supervisor"]) if "supervisor" in config else None,
        config_hash=config_hash(config, params_text),
        config=config,
        fdi_outputs=fdi_outputs,
    )
    if kind == "simulate":
        cell_params(spec)  # gains out of range are caught here, before anything runs
        if spec.n_scenarios > 2**40:
            raise ValueError(f"sweep has {spec.n_scenarios} scenarios; at most 2**40")
        # the per-cell tables hold a row per cell, the merged results a row per scenario
        check_memory(
            f"the sweep's {spec.n_scenarios} scenarios ({spec.n_cells} cells) merged",
            400.0 * spec.n_scenarios + 2000.0 * spec.n_cells,
            "fewer grid values or samples per cell, or split the sweep",
        )
    return spec


def _parse_sweep_table(sweep: dict, where: str, base_dir) -> dict:
    """The ``[sweep]`` table as ``SweepSpec`` fields (and the params file's text, for the hash)."""
    _check_keys("sweep", sweep, SWEEP_KEYS)
    kind = sweep.get("kind", "simulate")
    if kind not in KINDS:
        raise ValueError(f"sweep.kind must be one of {', '.join(KINDS)}, got {kind!r}")
    name = sweep.get("name", Path(where).stem if where != "<dict>" else "sweep")
    if not isinstance(name, str) or not name:
        raise ValueError(f"sweep.name must be a non-empty string, got {name!r}")
    seed = int(check_seed("sweep.seed", sweep.get("seed", 0)))
    dtype = sweep.get("dtype", "float32")
    if dtype not in ("float32", "float64"):
        raise ValueError(f"sweep.dtype must be 'float32' or 'float64', got {dtype!r}")
    dt = sweep.get("dt", DEFAULT_DT)
    check_range("sweep.dt", np.nan if isinstance(dt, (str, bool)) else dt, 0.0, None, lo_open=True, unit="s")
    params_file, params_text = sweep.get("params_file"), None
    if params_file is not None:
        if not isinstance(params_file, str):
            raise ValueError(f"sweep.params_file must be a path string, got {params_file!r}")
        pf = Path(params_file)
        params_file = str(pf if pf.is_absolute() else Path(base_dir) / pf)
        io.load_params(params_file)  # validates
        params_text = io.read_text(params_file, "params file")
    plant, model = sweep.get("plant", "servo"), sweep.get("model", "servo")
    for key, value in (("plant", plant), ("model", model)):
        if value not in PLANTS:
            raise ValueError(f"sweep.{key} must be one of {', '.join(repr(k) for k in PLANTS)}, got {value!r}")
    try:
        generator = check_generator_name(sweep.get("generator", "observer"))
    except ValueError as exc:
        raise ValueError(f"sweep.{exc}") from exc
    return dict(
        plant=plant,
        model=model,
        generator=generator,
        name=name,
        kind=kind,
        seed=seed,
        samples=check_positive_int("sweep.samples (scenarios per cell)", sweep.get("samples", 16)),
        steps=_checked_steps(sweep.get("steps", 3000)),
        chunk_size=_checked_chunk_size(sweep.get("chunk_size", 4096)),
        dtype=dtype,
        dt=float(dt),
        params_file=params_file,
        params_text=params_text,
        outputs=sweep.get("outputs"),
    )


def _parse_outputs(outputs, kind: str, n_joints: int):
    """``sweep.outputs``: a list of output names or a comma-separated string (None: every encoder)."""
    if outputs is None:
        return None
    if kind != "simulate":
        raise ValueError(f"sweep.outputs is for sweep.kind = 'simulate'; a '{kind}' sweep is purely kinematic")
    if not isinstance(outputs, str) and not (isinstance(outputs, list) and all(isinstance(o, str) for o in outputs)):
        raise ValueError(f"sweep.outputs must be a list of output names (or a comma-separated string), got {outputs!r}")
    return check_outputs("sweep.outputs", outputs, n_joints)


def _checked_steps(steps) -> int:
    steps = check_positive_int("sweep.steps (horizon in samples)", steps)
    if steps > MAX_STEPS:
        raise ValueError(f"sweep.steps = {steps} is more than {MAX_STEPS} samples (the step counters are int32)")
    return steps


def _checked_chunk_size(size) -> int:
    """Scenarios per chunk: positive, and a chunk (host inputs and device state) fits in memory."""
    size = check_positive_int("sweep.chunk_size (scenarios per chunk)", size)
    check_memory(f"sweep.chunk_size = {size} (one chunk)", 2 * memory_needed(size, 1, 3, False, 8), "lower sweep.chunk_size (4096 is the default)")
    return size


def _parse_factors(config: dict, arm, plant: str = "servo") -> dict:
    """``[scenario]`` (with the defaults of the factors not given) and ``[params]``."""
    scen_cfg = config.get("scenario", {})
    _check_keys("scenario", scen_cfg, SCENARIO_FACTORS)
    _check_conflicts(scen_cfg)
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
        factors[f"scenario.{k}"] = _parse_factor("scenario", k, v, SCENARIO_FACTORS[k], arm.n_joints, arm)
    par_cfg = config.get("params", {})
    _check_keys("params", par_cfg, PARAM_FACTORS)
    for k, v in par_cfg.items():
        factors[f"params.{k}"] = _parse_factor("params", k, v, PARAM_FACTORS[k], arm.n_joints, arm)
    if "scenario.blocking_angle" in factors:
        _check_blocking(factors, arm)
    return factors


def _parse_supervisor(sup) -> dict:
    """``[supervisor]``: ``Supervisor`` fields."""
    _check_keys("supervisor", sup, SUPERVISOR_KEYS)
    out = {}
    for k, unit in (("speed", "rad/s"), ("min_duration", "s")):
        if k in sup:
            check_range(f"supervisor.{k}", _numbers(f"supervisor.{k}", sup[k], 1)[0], 0.0, None, lo_open=True, unit=unit)
            out[k] = float(sup[k])
    for k, lo in (("period", 1), ("slots", 0)):
        if k in sup:
            v = sup[k]
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"supervisor.{k} must be an integer >= {lo}, got {v!r}")
            out[k] = v
    return out


def _check_conflicts(cfg):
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


def _check_blocking(factors, arm):
    f = factors["scenario.fault"]
    faults = f.values if f.kind == "grid" else (f.values[None] if f.kind == "fixed" else np.stack([f.high]))
    faulty = np.any(np.asarray(faults) > 0, axis=0)
    if not np.any(faulty):
        raise ValueError("scenario.blocking_angle needs a fault with some k > 0 in scenario.fault")
    lo = float(np.max(np.asarray(arm.lower)[faulty]))
    hi = float(np.min(np.asarray(arm.upper)[faulty]))
    b = factors["scenario.blocking_angle"]
    vals = b.values if b.kind != "random" else np.stack([b.low, b.high])
    _range_check("scenario.blocking_angle", vals, (False, lo, hi, False, False, "rad (limits of the faulty joints)", ""))


def _parse_plot(i, p, factors, kind):
    where = f"plot[{i}]"
    _check_keys(where, p, PLOT_KEYS)
    pkind = p.get("kind", "line")
    allowed = {"simulate": ("line", "heatmap"), "zone_area": ("zone_area",), "reach_map": ("reach_map",)}[kind]
    if pkind not in allowed:
        raise ValueError(f"{where}.kind must be one of {', '.join(allowed)} for a '{kind}' sweep, got {pkind!r}")
    out = dict(kind=pkind, title=p.get("title", ""), file=p.get("file", f"plot_{i}.png"), logx=bool(p.get("logx", False)), logy=bool(p.get("logy", False)))
    if not str(out["file"]).endswith(".png") or "/" in str(out["file"]):
        raise ValueError(f"{where}.file must be a file name ending in .png, got {out['file']!r}")
    if kind != "simulate":
        return out
    axes = {f.key: f for f in factors.values() if f.kind == "grid"}

    def axis(k, required):
        v = p.get(k)
        if v is None:
            if required:
                raise ValueError(f"{where}.{k} is required: a grid factor, one of {', '.join(sorted(axes)) or '(none: the sweep has no grid)'}")
            return None
        full = v if "." in v else (f"scenario.{v}" if f"scenario.{v}" in axes else f"params.{v}")
        if full not in axes:
            raise ValueError(f"{where}.{k} = {v!r} is not a grid factor of this sweep; grid factors: {', '.join(sorted(axes)) or '(none)'}")
        return full

    out["x"] = axis("x", True)
    ys = p.get("y", ["delay_mean_ms"])
    ys = [ys] if isinstance(ys, str) else ys
    for y in ys:
        if y not in SUMMARY_COLUMNS:
            raise ValueError(f"{where}.y = {y!r} is not a summary column; allowed: {', '.join(SUMMARY_COLUMNS)}")
    out["y"] = ys
    if pkind == "heatmap":
        out["group"] = axis("group", True)  # the heatmap's vertical axis
    else:
        out["group"] = axis("group", False)
    out["facet"] = axis("facet", False)
    used = [out["x"], out["group"], out["facet"]]
    used = [u for u in used if u]
    if len(set(used)) != len(used):
        raise ValueError(f"{where}: x, group and facet must be different factors")
    return out


def _parse_kinematic(kind, cfg, arm):
    n = arm.n_joints
    if kind == "zone_area":
        _check_keys("zone_area", cfg, {"joints", "angles", "grid_check"})
        joints = cfg.get("joints", list(range(1, n + 1)))
        if not isinstance(joints, list) or not joints or any(isinstance(j, bool) or not isinstance(j, int) or not 1 <= j <= n for j in joints):
            raise ValueError(f"zone_area.joints must be a list of joint numbers in [1, {n}], got {joints!r}")
        ang = cfg.get("angles", {"num": 46})
        _check_keys("zone_area.angles", ang, {"num"})
        num = check_positive_int("zone_area.angles.num", ang.get("num", 46))
        grid = cfg.get("grid_check", 300)
        if grid != 0:
            grid = check_positive_int("zone_area.grid_check (grid points per axis, 0: off)", grid)
        return dict(joints=joints, num=num, grid_check=grid)
    _check_keys("reach_map", cfg, {"joint", "angle", "resolution"})
    joint = cfg.get("joint", 2)
    if isinstance(joint, bool) or not isinstance(joint, int) or not 1 <= joint <= n:
        raise ValueError(f"reach_map.joint must be a joint number in [1, {n}], got {joint!r}")
    angle = cfg.get("angle", 0.5)
    lo, hi = float(np.asarray(arm.lower)[joint - 1]), float(np.asarray(arm.upper)[joint - 1])
    _range_check("reach_map.angle", np.asarray(angle, np.float64), (False, lo, hi, False, False, f"rad (limits of joint {joint})", ""))
    res = check_positive_int("reach_map.resolution (grid points per axis)", cfg.get("resolution", 121))
    return dict(joint=joint, angle=float(angle), resolution=res)


def cell_params(spec: SweepSpec, param_cell: int = 0):
    """``SimParams`` of params cell ``param_cell`` (grid index, C-order over the params axes)."""

    idx = np.unravel_index(param_cell, [len(f.values) for f in spec.param_axes]) if spec.param_axes else ()
    chosen = {}
    for f in spec.factors.values():
        if f.section != "params":
            continue
        v = f.values if f.kind == "fixed" else f.values[idx[spec.param_axes.index(f)]]
        chosen[f.name] = v if f.per_joint else v[0]
    for k in INTEGER_PARAMS:
        if k in chosen:
            chosen[k] = int(chosen[k])
    if spec.params_file:
        params = with_values(io.load_params(spec.params_file), **chosen)
        if spec.fdi_outputs is not None:  # sweep.outputs over the file's
            params = with_outputs(params, spec.fdi_outputs)
        return params
    try:
        return default_params(spec.dt, model=spec.model, outputs=spec.fdi_outputs, generator=spec.generator, **chosen)
    except ValueError as exc:
        raise ValueError(f"params: {exc}") from exc


def describe(spec: SweepSpec) -> str:
    """A few lines: the grid axes, cells, scenarios and chunks."""
    lines = [f"sweep '{spec.name}' ({spec.kind})"]
    if spec.kind != "simulate":
        return "\n".join(lines + [f"  {k} = {v}" for k, v in spec.extra.items()])
    for f in spec.axes:
        lines.append(
            f"  grid   {f.key}: {len(f.values)} values: " + ", ".join(f.label(i) for i in range(min(6, len(f.values)))) + (" ..." if len(f.values) > 6 else "")
        )
    for f in spec.factors.values():
        if f.kind == "random":
            lines.append(f"  random {f.key}: U({_vec(f.low)}, {_vec(f.high)})")
        elif f.kind == "fixed":
            lines.append(f"  fixed  {f.key} = {_vec(f.values)}")
    lines.append(
        f"  {spec.n_cells} cells x {spec.samples} samples = {spec.n_scenarios} scenarios x {spec.steps} steps; "
        f"{spec.n_chunks} chunks of {spec.chunk_size}; seed {spec.seed}; {spec.dtype}"
    )
    return "\n".join(lines)


def _vec(v):
    v = np.atleast_1d(v)
    return f"{v[0]:g}" if v.size == 1 else "(" + ", ".join(f"{x:g}" for x in v) + ")"
