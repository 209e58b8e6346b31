"""Parameter sweeps: TOML configs, deterministic chunks, resumable runs, summaries and plots.

A sweep is a TOML file (format in ``README.md``, section "Parameter sweeps"). It names
*factors*: scenario fields (``[scenario]``) and shared gains/thresholds (``[params]``). Each
factor is

- fixed: a number (a per-joint factor also takes a list of ``J`` numbers);
- a grid axis: a list of numbers for scalar factors, or ``{values = [...]}`` (entries
  numbers or ``J``-vectors), or ``{start, stop, num}`` (``log = true`` for a geometric grid);
- random: ``{low, high}``, uniform per scenario (scenario factors only).

The grid axes span the *cells* (cartesian product, in file order); each cell holds
``samples`` scenarios. Scenario ``s`` of a params cell belongs to scenario cell
``s % C`` (so every chunk covers all cells evenly). Scenarios are generated per chunk by a
generator seeded with ``(seed, chunk index within the params cell)`` only: a chunk's
scenarios never depend on which chunks ran before (resume, many processes), and every
params cell sees the same scenarios (common random numbers: gains are compared on equal
footing).

Blocking position: in this simulator a blocked joint stays at its angle at onset. A
``blocking_angle`` factor therefore starts every faulty joint (``k > 0``) at that angle
with the fault active from ``t = 0`` (onset 0, before the move starts): the joint is then
blocked exactly at the angle, and the move asked of it (goal at least ``min_move`` away)
excites it. ``theta0_true`` in the results confirms the realised angle.

Everything here except :func:`run_sweep` and the plots is a pure function of the spec.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import tomllib
from pathlib import Path

import numpy as np

from . import io
from ._validation import check_positive_int
from .arm import Arm
from .faults import all_fault_matrices, fault_label
from .plant import DEFAULT_DT, DEFAULT_GAIN, DEFAULT_TAU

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
}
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
PARAM_FACTORS = {
    "kp": (True, 0.0, INF, True, True, "V/rad", "PI proportional gain"),
    "ki": (True, 0.0, INF, False, True, "V/rad/s", "PI integral gain"),
    "u_max": (True, 0.0, INF, True, True, "V", "command saturation"),
    "k_r": (True, 0.0, INF, True, True, "", "observer gain K_R"),
    "k_i": (True, 0.0, INF, False, True, "1/s", "observer gain K_I"),
    "threshold": (True, 0.0, INF, True, True, "V", "alarm threshold h"),
    "hold": (False, 1, INF, False, True, "samples", "consecutive samples above h (integer)"),
    "smoothing": (False, 0.0, 1.0, False, True, "", "statistic smoothing"),
    "effort_gain": (True, 0.0, 1.0, False, True, "", "adaptive threshold gain a (V per V of command)"),
    "effort_pole": (False, 0.0, 1.0, False, True, "", "pole of the command low-pass of the adaptive threshold"),
    "drive_level": (False, 0.0, INF, True, True, "V", "drive level for k_hat"),
}
SWEEP_KEYS = {"name", "kind", "seed", "samples", "steps", "chunk_size", "dtype", "dt", "params_file", "description"}
OUTPUT_KEYS = {"scenario_csv", "plots"}
ARM_KEYS = {"lengths", "lower", "upper"}
PLOT_KEYS = {"kind", "x", "y", "group", "facet", "title", "file", "logx", "logy"}
TOP_KEYS = {"sweep", "arm", "scenario", "params", "supervisor", "outputs", "plot", "zone_area", "reach_map"}
SUPERVISOR_KEYS = {"speed", "min_duration", "period", "slots"}
RECOVER_TOL = 5e-3  # m: a faulty run "recovers" when it ends this close to the target with no alarm
KINDS = ("simulate", "zone_area", "reach_map")

SUMMARY_COLUMNS = (
    "n", "faulty", "undetectable", "marginal", "marginal_detection_rate", "detection_rate", "delay_mean_ms", "delay_p50_ms", "delay_p95_ms",
    "isolation_accuracy", "isolation_delay_mean_ms", "false_alarm_rate", "missed_rate", "final_tip_error_mean_m",
    "target_reachable_rate", "replanned_rate", "alarm_rate", "alarm_correct_rate", "recovered_rate", "optimal_error_mean_m",
    "excess_error_mean_m",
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
    factors: dict  # key -> Factor
    plots: tuple
    outputs: dict
    extra: dict  # kind-specific tables (zone_area, reach_map)
    supervisor: dict | None  # Supervisor fields, or None: plain FDI without re-planning
    config_hash: str
    config: dict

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


# ----------------------------------------------------------------------------- parsing


def _fmt_range(lo, hi, lo_open, hi_open, unit):
    lo_s = "-inf" if lo is None or lo == -INF else f"{lo:g}"
    hi_s = "inf" if hi is None or hi == INF else f"{hi:g}"
    return f"{'(' if lo_open else '['}{lo_s}, {hi_s}{')' if hi_open else ']'}" + (f" {unit}" if unit else "")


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
    _, lo, hi, lo_open, hi_open, unit, _ = bounds
    arr = np.asarray(arr, np.float64)
    bad = np.isnan(arr)
    if lo is not None:
        bad |= (arr <= lo) if lo_open else (arr < lo)
    if hi is not None:
        bad |= (arr >= hi) if hi_open else (arr > hi)
    if np.any(bad):
        v = arr[np.unravel_index(int(np.argmax(bad)), arr.shape)] if arr.ndim else arr
        raise ValueError(f"{key} = {float(v):g} is outside its allowed range {_fmt_range(lo, hi, lo_open, hi_open, unit)}")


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
                raise ValueError(f"{key}: params are shared by every scenario of a chunk and cannot be random; use a grid ({{values = [...]}} or {{start, stop, num}})")
            for k in ("low", "high"):
                if k not in raw:
                    raise ValueError(f"{key} random range needs 'low' and 'high'; '{key}.{k}' is missing")
            low = _numbers(f"{key}.low", raw["low"], d)
            high = _numbers(f"{key}.high", raw["high"], d)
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
    if name == "hold" and np.any(values != np.round(values)):
        raise ValueError(f"{key} must be an integer number of samples, got {values.ravel().tolist()}")
    _check_factor_values(key, name, values, bounds, arm)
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
    path = Path(path_or_text)
    try:
        text = path.read_text()
    except FileNotFoundError as exc:
        raise ValueError(f"sweep file {path} does not exist") from exc
    try:
        return tomllib.loads(text), str(path)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"sweep file {path} is not valid TOML: {exc}") from exc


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
    sweep = config.get("sweep", {})
    _check_keys("sweep", sweep, SWEEP_KEYS)
    kind = sweep.get("kind", "simulate")
    if kind not in KINDS:
        raise ValueError(f"sweep.kind must be one of {', '.join(KINDS)}, got {kind!r}")
    name = sweep.get("name", Path(where).stem if where != "<dict>" else "sweep")
    if not isinstance(name, str) or not name:
        raise ValueError(f"sweep.name must be a non-empty string, got {name!r}")
    seed = sweep.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"sweep.seed must be an integer >= 0, got {seed!r}")
    samples = check_positive_int("sweep.samples (scenarios per cell)", sweep.get("samples", 16))
    steps = check_positive_int("sweep.steps (horizon in samples)", sweep.get("steps", 3000))
    chunk_size = check_positive_int("sweep.chunk_size (scenarios per chunk)", sweep.get("chunk_size", 4096))
    dtype = sweep.get("dtype", "float32")
    if dtype not in ("float32", "float64"):
        raise ValueError(f"sweep.dtype must be 'float32' or 'float64', got {dtype!r}")
    dt = sweep.get("dt", DEFAULT_DT)
    _range_check("sweep.dt", np.asarray(dt, np.float64) if not isinstance(dt, (str, bool)) else np.nan, (False, 0.0, INF, True, True, "s", ""))
    params_file, params_text = sweep.get("params_file"), None
    if params_file is not None:
        if not isinstance(params_file, str):
            raise ValueError(f"sweep.params_file must be a path string, got {params_file!r}")
        pf = Path(params_file)
        params_file = str(pf if pf.is_absolute() else Path(base_dir) / pf)
        io.load_params(params_file)  # validates
        params_text = Path(params_file).read_text()

    arm_cfg = config.get("arm", {})
    _check_keys("arm", arm_cfg, ARM_KEYS)
    arm = Arm(**{k: np.asarray(v, np.float64) for k, v in arm_cfg.items()}) if arm_cfg else Arm()
    n_joints = arm.n_joints

    outputs = config.get("outputs", {})
    _check_keys("outputs", outputs, OUTPUT_KEYS)
    for k in OUTPUT_KEYS:
        if k in outputs and not isinstance(outputs[k], bool):
            raise ValueError(f"outputs.{k} must be true or false, got {outputs[k]!r}")
    outputs = dict(dict(scenario_csv=True, plots=True), **outputs)

    factors = {}
    extra = {}
    if kind == "simulate":
        for section in ("zone_area", "reach_map"):
            if section in config:
                raise ValueError(f"[{section}] belongs to sweep.kind = '{section}', not '{kind}'")
        scen_cfg = config.get("scenario", {})
        _check_keys("scenario", scen_cfg, SCENARIO_FACTORS)
        _check_conflicts(scen_cfg)
        merged = dict(scen_cfg)
        for k, v in SCENARIO_DEFAULTS.items():
            if k == "onset_fraction" and ("onset" in scen_cfg or "blocking_angle" in scen_cfg):
                continue
            merged.setdefault(k, v)
        for k, v in merged.items():  # file order first, then the defaults
            factors[f"scenario.{k}"] = _parse_factor("scenario", k, v, SCENARIO_FACTORS[k], n_joints, arm)
        par_cfg = config.get("params", {})
        _check_keys("params", par_cfg, PARAM_FACTORS)
        for k, v in par_cfg.items():
            factors[f"params.{k}"] = _parse_factor("params", k, v, PARAM_FACTORS[k], n_joints, arm)
        if "scenario.blocking_angle" in factors:
            _check_blocking(factors, arm)
    else:
        for section in ("scenario", "params"):
            if section in config:
                raise ValueError(f"[{section}] is for sweep.kind = 'simulate'; a '{kind}' sweep is purely kinematic")
        extra = _parse_kinematic(kind, config.get(kind, {}), arm)

    supervisor = None
    if "supervisor" in config:
        if kind != "simulate":
            raise ValueError(f"[supervisor] is for sweep.kind = 'simulate', not '{kind}'")
        sup = config["supervisor"]
        _check_keys("supervisor", sup, SUPERVISOR_KEYS)
        supervisor = {}
        for k, lo, open_, unit in (("speed", 0.0, True, "rad/s"), ("min_duration", 0.0, True, "s")):
            if k in sup:
                _range_check(f"supervisor.{k}", np.asarray(_numbers(f"supervisor.{k}", sup[k], 1)[0]), (False, lo, INF, open_, True, unit, ""))
                supervisor[k] = float(sup[k])
        for k, lo in (("period", 1), ("slots", 0)):
            if k in sup:
                v = sup[k]
                if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                    raise ValueError(f"supervisor.{k} must be an integer >= {lo}, got {v!r}")
                supervisor[k] = v
    plots = tuple(_parse_plot(i, p, factors, kind) for i, p in enumerate(config.get("plot", [])))
    spec = SweepSpec(
        name=name, kind=kind, seed=seed, samples=samples, steps=steps, chunk_size=chunk_size, dtype=dtype, dt=float(dt),
        arm=arm, params_file=params_file, factors=factors, plots=plots, outputs=outputs, extra=extra, supervisor=supervisor,
        config_hash=config_hash(config, params_text), config=config,
    )
    if kind == "simulate":
        cell_params(spec)  # gains out of range are caught here, before anything runs
        if spec.n_scenarios > 2**40:
            raise ValueError(f"sweep has {spec.n_scenarios} scenarios; at most 2**40")
    return spec


def _check_conflicts(cfg):
    groups = [("onset", "onset_fraction", "blocking_angle"), ("theta_goal", "target_x")]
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
    from .simulate import SimParams, default_params

    idx = np.unravel_index(param_cell, [len(f.values) for f in spec.param_axes]) if spec.param_axes else ()
    chosen = {}
    for f in spec.factors.values():
        if f.section != "params":
            continue
        v = f.values if f.kind == "fixed" else f.values[idx[spec.param_axes.index(f)]]
        chosen[f.name] = v if f.per_joint else v[0]
    if spec.params_file:
        base = io.load_params(spec.params_file)
        if "hold" in chosen:
            chosen["hold"] = int(chosen["hold"])
        c, o, d = base.controller, base.observer, base.detector
        pick = lambda k, old: np.asarray(chosen.get(k, old), np.float64)  # noqa: E731
        try:
            return SimParams(
                dt=base.dt,
                controller=dataclasses.replace(c, kp=pick("kp", c.kp), ki=pick("ki", c.ki), u_max=pick("u_max", c.u_max)),
                observer=dataclasses.replace(o, k_r=pick("k_r", o.k_r), k_i=pick("k_i", o.k_i)),
                detector=dataclasses.replace(d, threshold=pick("threshold", d.threshold), hold=np.int32(chosen.get("hold", d.hold)),
                                             smoothing=pick("smoothing", d.smoothing), effort_gain=pick("effort_gain", d.effort_gain),
                                             effort_pole=pick("effort_pole", d.effort_pole),
                                             drive_level=pick("drive_level", d.drive_level)),
            )
        except ValueError as exc:
            raise ValueError(f"params: {exc}") from exc
    if "hold" in chosen:
        chosen["hold"] = int(chosen["hold"])
    try:
        return default_params(spec.dt, **chosen)
    except ValueError as exc:
        raise ValueError(f"params: {exc}") from exc


# ----------------------------------------------------------------------------- chunks


def chunk_rows(spec: SweepSpec, chunk: int) -> tuple[int, int, int]:
    """``(param_cell, first, stop)``: chunk ``chunk`` covers scenarios ``first:stop`` of its
    params cell (0-based within the cell; ``stop - first <= chunk_size``)."""
    if not 0 <= chunk < spec.n_chunks:
        raise ValueError(f"chunk index must be in [0, {spec.n_chunks - 1}], got {chunk}")
    p, j = divmod(chunk, spec.chunks_per_param_cell)
    first = j * spec.chunk_size
    return p, first, min(first + spec.chunk_size, spec.per_param_cell)


def chunk_scenarios(spec: SweepSpec, chunk: int):
    """The scenarios of one chunk: a pure function of ``(spec, chunk)``.

    Returns:
      ``(scenario, params, columns)``: a ``Scenario`` batch of ``stop - first`` rows (numpy,
      float64), the chunk's ``SimParams``, and per-scenario input columns
      (``index``, ``cell``, ``param_cell``, ``sample``, the factor values, realised onset,
      start and goal).
    """
    from .scenarios import make_scenarios

    p, first, stop = chunk_rows(spec, chunk)
    n = stop - first
    arm = spec.arm
    J = arm.n_joints
    C = spec.n_scenario_cells
    s = np.arange(first, stop, dtype=np.int64)
    scen_cell = s % C
    sample = s // C
    axes = spec.scenario_axes
    sub = np.unravel_index(scen_cell, [len(f.values) for f in axes]) if axes else ()
    j = chunk % spec.chunks_per_param_cell
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, j, 0x5EE9]))

    vals = {}
    for key in SCENARIO_FACTORS:  # fixed order: the random stream does not depend on file order
        f = spec.factors.get(f"scenario.{key}")
        if f is None:
            continue
        d = J if f.per_joint else 1
        if f.kind == "fixed":
            v = np.broadcast_to(f.values, (n, d))
        elif f.kind == "grid":
            v = f.values[sub[axes.index(f)]]
        else:
            v = f.low + (f.high - f.low) * rng.random((n, d))
        vals[key] = v if f.per_joint else v[:, 0]

    lower, upper = np.asarray(arm.lower), np.asarray(arm.upper)
    span = upper - lower
    fault = vals["fault"]
    start = vals["theta_start"] if "theta_start" in vals else lower + span * rng.random((n, J))
    if "blocking_angle" in vals:
        start = np.where(fault > 0, vals["blocking_angle"][:, None], start)
    if "theta_goal" in vals:
        goal = vals["theta_goal"]
    elif "target_x" in vals:
        target = np.stack([vals["target_x"], vals["target_y"]], -1)
        theta, target_reachable, _ = _nearest_fixed(arm, np.zeros((n, J), bool), np.zeros((n, J)), target, start)
        goal = np.clip(theta, lower, upper)
    else:
        need = np.minimum(vals["min_move"][:, None], 0.45 * span)
        goal = lower + span * rng.random((n, J))
        for _ in range(200):
            short = np.abs(goal - start) < need
            if not short.any():
                break
            goal = np.where(short, lower + span * rng.random((n, J)), goal)
    move_start, duration = vals["move_start"], vals["duration"]
    if "blocking_angle" in vals:
        onset = np.zeros(n)
    elif "onset" in vals:
        onset = vals["onset"]
    else:
        onset = move_start + duration * vals["onset_fraction"]
    m = vals["mismatch"][:, None]
    tau = np.asarray(DEFAULT_TAU) * (1.0 + m * rng.uniform(-1.0, 1.0, (n, J)))
    gain = np.asarray(DEFAULT_GAIN) * (1.0 + m * rng.uniform(-1.0, 1.0, (n, J)))
    seeds = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
    scen = make_scenarios(
        start, goal, move_start=move_start, move_duration=duration, fault=fault, onset=onset, tau=tau, gain=gain,
        encoder_noise=vals["encoder_noise"], gripper_noise=vals["gripper_noise"], seed=seeds, dt=spec.dt,
    )
    cols = dict(index=p * spec.per_param_cell + s, cell=p * C + scen_cell, param_cell=np.full(n, p, np.int64), sample=sample)
    for key, v in vals.items():
        if key in ("theta_start", "theta_goal"):
            continue
        _put(cols, key, v)
    if spec.param_axes:  # the params cell's grid values
        pidx = np.unravel_index(p, [len(f.values) for f in spec.param_axes])
        for pf, i in zip(spec.param_axes, pidx):
            v = np.broadcast_to(pf.values[i], (n, len(pf.values[i])))
            _put(cols, f"params_{pf.name}", v if pf.per_joint else v[:, 0])
    cols["onset_time"] = scen.onset
    if "target_x" in vals:
        cols["target_reachable"] = target_reachable
    _put(cols, "theta_start", scen.theta_start)
    _put(cols, "theta_goal", scen.theta_goal)
    return scen, cell_params(spec, p), cols


def _put(cols, name, v):
    v = np.asarray(v)
    if v.ndim == 1:
        cols[name] = v
    else:
        for i in range(v.shape[1]):
            cols[f"{name}_{i + 1}"] = v[:, i]


def metrics_columns(metrics) -> dict:
    """Batched ``Metrics`` as flat per-scenario columns: (B, J) fields become ``name_1..J``,
    ``final_tip`` becomes ``final_tip_x``, ``final_tip_y``."""
    cols = {}
    for k, v in io.metrics_arrays(metrics).items():
        if k == "final_tip":
            cols["final_tip_x"], cols["final_tip_y"] = v[:, 0], v[:, 1]
        else:
            _put(cols, k, v)
    return cols


def run_chunk(spec: SweepSpec, chunk: int) -> dict:
    """Simulates one chunk, padded to ``chunk_size`` rows (one compiled shape for the whole
    sweep); returns its per-scenario columns (inputs and metrics), padding dropped."""
    return finish_chunk(spec, *start_chunk(spec, chunk))


def start_chunk(spec: SweepSpec, chunk: int, generated=None):
    """Generates (unless ``generated = chunk_scenarios(spec, chunk)`` is given) and
    dispatches one chunk; see :func:`finish_chunk`."""
    import jax.numpy as jnp

    from .parallel import pad_to
    from .simulate import simulate

    scen, params, cols = chunk_scenarios(spec, chunk) if generated is None else generated
    size = len(cols["index"])
    padded = pad_to(scen, spec.chunk_size)
    sup = None
    if spec.supervisor is not None:
        from .supervisor import Supervisor

        sup = Supervisor(**spec.supervisor)
    metrics = simulate(padded, arm=spec.arm, params=params, n_steps=spec.steps, dtype=jnp.dtype(spec.dtype), supervisor=sup)
    return metrics, cols, size


def finish_chunk(spec: SweepSpec, metrics, cols, size) -> dict:
    import jax

    m = jax.device_get(metrics)
    out = dict(cols)
    out.update({k: v[:size] for k, v in metrics_columns(m).items()})
    return out


# ----------------------------------------------------------------------------- runs on disk


def chunk_path(out: Path, chunk: int) -> Path:
    return Path(out) / "chunks" / f"chunk_{chunk:07d}.npz"


def manifest(spec: SweepSpec) -> dict:
    return dict(
        format=FORMAT, name=spec.name, kind=spec.kind, config_hash=spec.config_hash, config=spec.config,
        n_scenarios=spec.n_scenarios, n_cells=spec.n_cells, samples=spec.samples, steps=spec.steps,
        chunk_size=spec.chunk_size, n_chunks=spec.n_chunks, dtype=spec.dtype,
    )


def prepare_out(spec: SweepSpec, out, resume: bool) -> Path:
    """Creates ``out`` with its manifest, or checks the manifest of a sweep being resumed.

    A folder holding another sweep (different config hash) is always refused; a folder
    holding this sweep is refused without ``resume`` (nothing is overwritten silently).
    """
    out = Path(out)
    mpath = out / "manifest.json"
    if mpath.exists():
        try:
            old = json.loads(mpath.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{mpath} is not valid JSON; remove the folder or pick another --out") from exc
        if old.get("config_hash") != spec.config_hash:
            raise ValueError(f"--out {out} holds a different sweep ('{old.get('name')}', config hash {str(old.get('config_hash'))[:12]}...; "
                             f"this one is {spec.config_hash[:12]}...); pick another --out or remove it")
        if not resume:
            raise ValueError(f"--out {out} already holds this sweep; pass --resume to continue it (finished chunks are kept)")
        return out
    if resume and out.exists() and any(out.iterdir()):
        raise ValueError(f"--resume: {out} has no manifest.json, so it holds no sweep to resume")
    io.save_json(mpath, manifest(spec))
    return out


def my_chunks(n_chunks: int, process_id: int, num_processes: int) -> list[int]:
    """Chunk ``i`` goes to process ``i % num_processes``."""
    from .parallel import process_share

    return process_share(n_chunks, process_id, num_processes)


def run_sweep(spec: SweepSpec, out, *, resume: bool = False, process_id: int = 0, num_processes: int = 1,
              progress: bool = True, pause: float = 0.0) -> dict:
    """Runs this process's share of the chunks, writing each finished chunk atomically.

    Chunks already on disk are skipped (``resume``). Host work (generating the next chunk,
    writing the last one) overlaps the device's work on the current chunk: JAX dispatch is
    asynchronous. ``pause`` sleeps after each chunk (tests of kill-and-resume only).

    Returns timing in s: ``wall_s``; ``gen_s`` (generating scenarios on the host),
    ``sim_s`` (dispatching and waiting for the devices: the simulation), ``write_s``
    (columns and atomic chunk files); and ``chunks_run``, ``chunks_skipped``,
    ``scenarios_run``. The host overhead is ``wall_s - sim_s``.
    """
    from tqdm import tqdm

    out = prepare_out(spec, out, resume) if process_id == 0 else _wait_manifest(spec, out)
    mine = my_chunks(spec.n_chunks, process_id, num_processes)
    todo = [c for c in mine if not chunk_path(out, c).exists()]
    skipped = len(mine) - len(todo)
    size = lambda c: chunk_rows(spec, c)[2] - chunk_rows(spec, c)[1]  # noqa: E731
    total = sum(size(c) for c in mine)
    t0 = time.perf_counter()
    wait_s = write_s = gen_s = dispatch_s = 0.0
    run_scen = 0
    bar = tqdm(total=total, initial=total - sum(size(c) for c in todo), unit="scen", desc=spec.name, dynamic_ncols=True, disable=not progress)
    pending = None

    def finish(item):
        nonlocal wait_s, write_s, run_scen
        c, handle = item
        t = time.perf_counter()
        cols = finish_chunk(spec, *handle)
        t2 = time.perf_counter()
        io.save_npz(chunk_path(out, c), **cols)
        t3 = time.perf_counter()
        wait_s += t2 - t
        write_s += t3 - t2
        run_scen += handle[2]
        bar.update(handle[2])
        bar.set_postfix_str(f"{run_scen / (time.perf_counter() - t0):.3g} scen/s, {run_scen * spec.steps / (time.perf_counter() - t0):.3g} scen-steps/s")
        if pause:
            time.sleep(pause)

    try:
        for c in todo:
            t = time.perf_counter()
            generated = chunk_scenarios(spec, c)
            t2 = time.perf_counter()
            handle = start_chunk(spec, c, generated)
            gen_s += t2 - t
            dispatch_s += time.perf_counter() - t2
            if pending is not None:
                finish(pending)
            pending = (c, handle)
        if pending is not None:
            finish(pending)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    return dict(chunks_run=len(todo), chunks_skipped=skipped, scenarios_run=run_scen, wall_s=wall, gen_s=gen_s,
                sim_s=dispatch_s + wait_s, wait_s=wait_s, write_s=write_s,
                process_id=process_id, num_processes=num_processes)


def _wait_manifest(spec, out, timeout=600.0):
    out = Path(out)
    t0 = time.time()
    while not (out / "manifest.json").exists():
        if time.time() - t0 > timeout:
            raise ValueError(f"process 0 wrote no {out}/manifest.json within {timeout:g} s")
        time.sleep(0.2)
    old = json.loads((out / "manifest.json").read_text())
    if old.get("config_hash") != spec.config_hash:
        raise ValueError(f"--out {out} holds a different sweep (config hash {str(old.get('config_hash'))[:12]}...)")
    return out


def missing_chunks(spec: SweepSpec, out) -> list[int]:
    return [c for c in range(spec.n_chunks) if not chunk_path(out, c).exists()]


def wait_for_chunks(spec, out, timeout: float, poll: float = 1.0) -> None:
    t0 = time.time()
    while True:
        missing = missing_chunks(spec, out)
        if not missing:
            return
        if time.time() - t0 > timeout:
            raise ValueError(f"{len(missing)} of {spec.n_chunks} chunks still missing after {timeout:g} s (first: {missing[0]}); "
                             "run the other processes, then `jaxfdi sweep FILE --out DIR --merge-only`")
        time.sleep(poll)


def load_results(spec: SweepSpec, out) -> dict:
    """Concatenates every chunk file (in chunk order = scenario order): per-scenario columns."""
    mpath = Path(out) / "manifest.json"
    if not mpath.exists():
        raise ValueError(f"{out} holds no sweep (no manifest.json)")
    if json.loads(mpath.read_text()).get("config_hash") != spec.config_hash:
        raise ValueError(f"{out} holds a different sweep than this config (config hash differs); pick the matching --out")
    missing = missing_chunks(spec, out)
    if missing:
        raise ValueError(f"{len(missing)} of {spec.n_chunks} chunks are missing in {out}/chunks (first: {missing[0]}); run with --resume to finish them")
    parts = []
    for c in range(spec.n_chunks):
        with np.load(chunk_path(out, c)) as z:
            parts.append({k: z[k] for k in z.files})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def cell_table(spec: SweepSpec) -> dict:
    """Per-cell grid values: ``cell`` (n_cells,), and per axis its value index and value
    columns (vectors as ``name_1..J``) and a ``_label`` column."""
    sizes = [len(f.values) for f in spec.axes]
    cells = np.arange(spec.n_cells)
    C = spec.n_scenario_cells
    sc_sizes = [len(f.values) for f in spec.scenario_axes]
    pa_sizes = [len(f.values) for f in spec.param_axes]
    p, c = np.divmod(cells, C)
    idx = list(np.unravel_index(c, sc_sizes)) if sc_sizes else []
    idx += list(np.unravel_index(p, pa_sizes)) if pa_sizes else []
    table = dict(cell=cells)
    for f, i in zip(spec.axes, idx):
        prefix = f.name if f.section == "scenario" else f"params_{f.name}"
        v = f.values[i]
        _put(table, prefix, v if f.per_joint else v[:, 0])
        table[f"{prefix}_label"] = np.asarray([f.label(k) for k in i])
        table[f"{prefix}_index"] = np.asarray(i)
    del sizes
    return table


def summarize_cells(spec: SweepSpec, res: dict) -> dict:
    """Per-cell summaries (vectorised over all scenarios with ``bincount``).

    Columns (besides the grid values of :func:`cell_table`): ``n``; ``faulty`` and
    ``undetectable`` and ``marginal`` counts (``Metrics``), ``marginal_detection_rate``;
    ``detection_rate`` and ``isolation_accuracy`` over the detectable (excited) faulty scenarios; ``delay_mean_ms``, ``delay_p50_ms``, ``delay_p95_ms`` of
    the detected ones; ``isolation_delay_mean_ms``; ``false_alarm_rate`` and
    ``missed_rate`` over all scenarios of the cell; ``final_tip_error_mean_m``. ``nan``
    where a rate has no scenario to count.
    """
    n_cells = spec.n_cells
    cell = res["cell"]
    cnt = lambda mask: np.bincount(cell, weights=mask.astype(np.float64), minlength=n_cells)  # noqa: E731
    with np.errstate(invalid="ignore", divide="ignore"):
        n = cnt(np.ones_like(cell, bool))
        faulty = res["faulty"].astype(bool)
        und = res["undetectable"].astype(bool)
        marg = res["marginal"].astype(bool)
        detectable = faulty & ~und & ~marg
        det = res["detected"].astype(bool)
        n_detectable = cnt(detectable)
        delay = np.where(det, res["detection_delay"].astype(np.float64), 0.0) * 1e3
        n_det = cnt(det)
        iso = res["isolation_correct"].astype(bool)
        table = cell_table(spec)
        table.update(
            n=n.astype(np.int64),
            faulty=cnt(faulty).astype(np.int64),
            undetectable=cnt(faulty & und).astype(np.int64),
            marginal=cnt(faulty & marg).astype(np.int64),
            marginal_detection_rate=cnt(det & marg) / cnt(faulty & marg),
            detection_rate=cnt(det & detectable) / n_detectable,
            delay_mean_ms=np.bincount(cell, weights=delay, minlength=n_cells) / n_det,
            isolation_accuracy=cnt(iso & detectable) / n_detectable,
            isolation_delay_mean_ms=np.bincount(cell, weights=np.where(iso, res["isolation_delay"].astype(np.float64), 0.0) * 1e3, minlength=n_cells) / cnt(iso),
            false_alarm_rate=cnt(res["false_alarm"].astype(bool)) / n,
            missed_rate=cnt(res["missed"].astype(bool)) / n,
            final_tip_error_mean_m=np.bincount(cell, weights=res["final_tip_error"].astype(np.float64), minlength=n_cells) / n,
            target_reachable_rate=cnt(res["target_reachable"].astype(bool)) / n if "target_reachable" in res else np.ones(n_cells),
        )
        if "alarm_unreachable" in res:
            alarm = res["alarm_unreachable"].astype(bool)
            recovered = faulty & ~alarm & (res["final_tip_error"] <= RECOVER_TOL)
            opt = res["optimal_tip_error"]
            has = np.isfinite(opt)
            table.update(
                replanned_rate=cnt(res["replanned"].astype(bool)) / n,
                alarm_rate=cnt(alarm) / n,
                alarm_correct_rate=cnt(res["alarm_correct"].astype(bool) & has) / cnt(has),
                recovered_rate=cnt(recovered) / cnt(faulty),
                optimal_error_mean_m=np.bincount(cell, weights=np.where(has, opt, 0.0), minlength=n_cells) / cnt(has),
                excess_error_mean_m=np.bincount(cell, weights=np.where(has, res["excess_error"], 0.0), minlength=n_cells) / cnt(has),
            )
    # percentiles: sort once by (cell, delay)
    order = np.lexsort((delay, cell))
    sel = order[det[order]]
    cs, ds = cell[sel], delay[sel]
    bounds = np.searchsorted(cs, np.arange(n_cells + 1))
    p50, p95 = np.full(n_cells, np.nan), np.full(n_cells, np.nan)
    for q, arr in ((50, p50), (95, p95)):
        for k in np.flatnonzero(np.diff(bounds) > 0):
            arr[k] = np.percentile(ds[bounds[k]:bounds[k + 1]], q)
    table["delay_p50_ms"], table["delay_p95_ms"] = p50, p95
    return table


def merge(spec: SweepSpec, out, *, scenario_csv: bool | None = None, plots: bool | None = None) -> dict:
    """Merges the chunk files into ``results.npz`` (+ ``results.csv``), per-cell
    ``cells.npz``/``cells.csv`` and the plots. Returns ``{"results": ..., "cells": ...}``
    paths and timing ``merge_s``."""
    t0 = time.perf_counter()
    out = Path(out)
    res = load_results(spec, out)
    cells = summarize_cells(spec, res)
    io.save_npz(out / "results.npz", **res)
    io.save_npz(out / "cells.npz", **cells)
    io.save_csv(out / "cells.csv", cells)
    written = ["results.npz", "cells.npz", "cells.csv"]
    if spec.outputs["scenario_csv"] if scenario_csv is None else scenario_csv:
        io.save_csv(out / "results.csv", res)
        written.append("results.csv")
    t_data = time.perf_counter() - t0
    if spec.outputs["plots"] if plots is None else plots:
        written += [p.name for p in plot_sweep(spec, cells, out)]
    io.save_json(out / "done.json", dict(config_hash=spec.config_hash, n_scenarios=spec.n_scenarios, files=written, merge_s=time.perf_counter() - t0))
    return dict(files=written, merge_data_s=t_data, merge_s=time.perf_counter() - t0, n_scenarios=len(res["index"]))


# ----------------------------------------------------------------------------- dry run


def describe(spec: SweepSpec) -> str:
    """A few lines: the grid axes, cells, scenarios and chunks."""
    lines = [f"sweep '{spec.name}' ({spec.kind})"]
    if spec.kind != "simulate":
        return "\n".join(lines + [f"  {k} = {v}" for k, v in spec.extra.items()])
    for f in spec.axes:
        lines.append(f"  grid   {f.key}: {len(f.values)} values: " + ", ".join(f.label(i) for i in range(min(6, len(f.values)))) + (" ..." if len(f.values) > 6 else ""))
    for f in spec.factors.values():
        if f.kind == "random":
            lines.append(f"  random {f.key}: U({_vec(f.low)}, {_vec(f.high)})")
        elif f.kind == "fixed":
            lines.append(f"  fixed  {f.key} = {_vec(f.values)}")
    lines.append(f"  {spec.n_cells} cells x {spec.samples} samples = {spec.n_scenarios} scenarios x {spec.steps} steps; "
                 f"{spec.n_chunks} chunks of {spec.chunk_size}; seed {spec.seed}; {spec.dtype}")
    return "\n".join(lines)


def _vec(v):
    v = np.atleast_1d(v)
    return f"{v[0]:g}" if v.size == 1 else "(" + ", ".join(f"{x:g}" for x in v) + ")"


__all__ = [
    "SweepSpec", "Factor", "load_sweep", "chunk_rows", "chunk_scenarios", "run_chunk", "run_sweep", "merge",
    "load_results", "summarize_cells", "describe", "missing_chunks", "config_hash",
]


# ----------------------------------------------------------------------------- kinematic sweeps


def _arc_pieces(center, radius, start, span, tol=1e-9):
    """Splits valid arcs where they cross each other (or where a coincident arc ends).

    Args:
      center: (A, 2), radius, start, span: (A,) of the arcs with radius > 0.
    Returns:
      list of ``(arc, t1, t2)`` absolute angle intervals in rad (``t1 < t2``), pieces
      duplicated by coincident arcs kept once.
    """
    A = len(radius)
    pieces, seen = [], set()
    for a in range(A):
        c1, r1, s1, w1 = center[a], radius[a], start[a], span[a]
        cuts = [0.0, w1]
        for b in range(A):
            if b == a:
                continue
            c2, r2, s2, w2 = center[b], radius[b], start[b], span[b]
            dvec = c2 - c1
            d = float(np.hypot(*dvec))
            if d < tol and abs(r1 - r2) < tol:  # same circle: the other arc's ends cut this one
                pts = [s2, s2 + w2]
                cuts += [float((t - s1) % TWO_PI) for t in pts]
                continue
            if d < tol or d > r1 + r2 + tol or d < abs(r1 - r2) - tol:
                continue
            x = (r1 * r1 - r2 * r2 + d * d) / (2 * d)
            h = math.sqrt(max(r1 * r1 - x * x, 0.0))
            ex = dvec / d
            perp = np.array([-ex[1], ex[0]])
            for sgn in (1.0, -1.0):
                p = c1 + x * ex + sgn * h * perp
                t_on_b = (math.atan2(p[1] - c2[1], p[0] - c2[0]) - s2) % TWO_PI
                if t_on_b > w2 + 1e-9 and t_on_b < TWO_PI - 1e-9:
                    continue
                cuts.append(float((math.atan2(p[1] - c1[1], p[0] - c1[0]) - s1) % TWO_PI))
        cuts = np.unique(np.clip([c for c in cuts if c <= w1 + 1e-12], 0.0, w1))
        for u1, u2 in zip(cuts[:-1], cuts[1:]):
            if u2 - u1 < 1e-10:
                continue
            mid = (s1 + 0.5 * (u1 + u2)) % TWO_PI
            key = (round(c1[0], 8), round(c1[1], 8), round(r1, 8), round(mid, 6), round(u2 - u1, 6))
            if key in seen:
                continue
            seen.add(key)
            pieces.append((a, s1 + u1, s1 + u2))
    return pieces


TWO_PI = 2 * math.pi


def zone_areas(arm: Arm, lock_mask, lock_theta0, *, offset: float = 1e-7):
    """Exact area of the tip's reachable set (fault zone) of each lock, by Green's theorem
    over the border pieces of the arcs of :func:`jaxfdi.workspace.zone_arcs`.

    The arcs are cut where they cross; a piece lies on the border when exactly one of the
    two points ``offset`` m off its midpoint (along the normal) is reachable
    (:func:`jaxfdi.workspace.is_reachable`, exact); it contributes
    ``+-(r^2 dt + r (c_x d sin t - c_y d cos t)) / 2``, signed so the zone lies on the left.
    Needs ``jax_enable_x64`` for the offset test to be meaningful (float32 headroom is
    5e-5 m).

    Args:
      arm: the arm.
      lock_mask: (L, J) bool, blocked joints; lock_theta0: (L, J) blocking angles in rad.
    Returns:
      (L,) areas in m^2 (0 for a zone that is an arc or a point).
    """
    from .faults import Lock
    from .workspace import zone_arcs

    mask = np.asarray(lock_mask, bool)
    th0 = np.asarray(lock_theta0, np.float64)
    arcs = zone_arcs(arm, Lock(mask, th0))
    c, r, s, w, v = (np.asarray(x, np.float64) if x is not arcs.valid else np.asarray(x) for x in (arcs.center, arcs.radius, arcs.start, arcs.span, arcs.valid))
    rows = []  # (lock, cx, cy, r, t1, t2)
    for L in range(mask.shape[0]):
        keep = v[L] & (r[L] > 1e-12)
        cc, rr, ss, ww = c[L][keep], r[L][keep], s[L][keep], w[L][keep]
        for a, t1, t2 in _arc_pieces(cc, rr, ss, ww):
            rows.append((L, cc[a][0], cc[a][1], rr[a], t1, t2))
    if not rows:
        return np.zeros(mask.shape[0])
    R = np.asarray(rows)
    lk = R[:, 0].astype(int)
    cx, cy, rad, t1, t2 = R[:, 1], R[:, 2], R[:, 3], R[:, 4], R[:, 5]
    tm = 0.5 * (t1 + t2)
    n = np.stack([np.cos(tm), np.sin(tm)], -1)
    mid = np.stack([cx, cy], -1) + rad[:, None] * n
    inner = _reachable_fixed(arm, mask[lk], th0[lk], mid - offset * n)
    outer = _reachable_fixed(arm, mask[lk], th0[lk], mid + offset * n)
    sign = np.where(inner & ~outer, 1.0, np.where(outer & ~inner, -1.0, 0.0))
    contrib = 0.5 * (rad**2 * (t2 - t1) + rad * (cx * (np.sin(t2) - np.sin(t1)) - cy * (np.cos(t2) - np.cos(t1))))
    return np.bincount(lk, weights=sign * contrib, minlength=mask.shape[0])


def grid_area(arm: Arm, lock_mask, lock_theta0, n: int = 300) -> np.ndarray:
    """Area of each lock's reachable set by counting an ``n x n`` grid of cell centres over
    the base's reach disc bounding box (a check of :func:`zone_areas`; error ~ perimeter x
    cell size). Returns (L,) m^2."""
    R = float(np.sum(np.asarray(arm.lengths)))
    h = 2 * R / n
    g = -R + h * (np.arange(n) + 0.5)
    pts = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    out = []
    for m, t in zip(np.asarray(lock_mask, bool), np.asarray(lock_theta0, np.float64)):
        count = np.sum(_reachable_fixed(arm, np.broadcast_to(m, (len(pts), len(m))), np.broadcast_to(t, (len(pts), len(t))), pts))
        out.append(float(count) * h * h)
    return np.asarray(out)


def _nearest_fixed(arm, mask, theta0, points, current=None, size: int = 4096):
    """``workspace.nearest_reachable`` row by row in fixed-size blocks: one compiled shape
    for any number of rows (``is_reachable`` is the same compiled function).

    Args: mask (M, J) bool, theta0 (M, J) rad, points (M, 2) m, current (M, J) rad or None
    (the middle of the limits). Returns numpy ``theta (M, J)``, ``reachable (M,)``,
    ``distance (M,)``."""
    from .faults import Lock
    from .workspace import nearest_reachable

    M, J = len(points), np.shape(mask)[-1]
    if current is None:
        current = np.broadcast_to(0.5 * (np.asarray(arm.lower) + np.asarray(arm.upper)), (M, J))
    dt = np.float64 if __import__("jax").config.jax_enable_x64 else np.float32
    args = [np.asarray(mask, bool), np.asarray(theta0, dt), np.asarray(points, dt), np.asarray(current, dt)]
    theta, reach, dist = np.zeros((M, J)), np.zeros(M, bool), np.zeros(M)
    for a in range(0, M, size):
        k = min(size, M - a)
        m, t, p, c = (np.concatenate([x[a:a + k], np.repeat(x[a + k - 1:a + k], size - k, 0)]) for x in args)
        r = nearest_reachable(arm, Lock(m, t), p, c)
        theta[a:a + k], reach[a:a + k], dist[a:a + k] = (np.asarray(v)[:k] for v in (r.theta, r.reachable, r.distance))
    return theta, reach, dist


def _reachable_fixed(arm, mask, theta0, points):
    """Exact reachability of ``points (M, 2)`` for locks ``mask, theta0 (M, J)``: (M,) bool."""
    return _nearest_fixed(arm, mask, theta0, points)[1]


def run_zone_area(spec: SweepSpec, out) -> dict:
    """Fault-zone area against the blocking angle of each joint (fig. 4 generalised).

    Writes ``zone_areas.csv``/``.npz`` (joint, angle_rad, angle_deg, area_m2, and the grid
    count ``grid_area_m2`` at a few angles when ``grid_check > 0``) and the plots; returns
    the table."""
    arm, ex = spec.arm, spec.extra
    J = arm.n_joints
    rows_mask, rows_th, joint_col, ang_col = [], [], [], []
    for j in ex["joints"]:
        angles = np.linspace(float(np.asarray(arm.lower)[j - 1]), float(np.asarray(arm.upper)[j - 1]), ex["num"])
        for a in angles:
            m = np.zeros(J, bool)
            m[j - 1] = True
            t = np.zeros(J)
            t[j - 1] = a
            rows_mask.append(m), rows_th.append(t), joint_col.append(j), ang_col.append(a)
    mask, th = np.asarray(rows_mask), np.asarray(rows_th)
    area = zone_areas(arm, mask, th)
    free = float(zone_areas(arm, np.zeros((1, J), bool), np.zeros((1, J)))[0])
    table = dict(joint=np.asarray(joint_col), angle_rad=np.asarray(ang_col), angle_deg=np.degrees(ang_col), area_m2=area,
                 area_fraction_of_zone0=area / free)
    gcheck = np.full(len(area), np.nan)
    if ex["grid_check"]:
        picks = np.unique(np.concatenate([np.flatnonzero(table["joint"] == j)[[0, len(np.flatnonzero(table["joint"] == j)) // 2, -1]] for j in ex["joints"]]))
        gcheck[picks] = grid_area(arm, mask[picks], th[picks], ex["grid_check"])
        free_grid = float(grid_area(arm, np.zeros((1, J), bool), np.zeros((1, J)), ex["grid_check"])[0])
    else:
        free_grid = float("nan")
    table["grid_area_m2"] = gcheck
    out = Path(out)
    io.save_csv(out / "zone_areas.csv", table)
    io.save_npz(out / "zone_areas.npz", zone0_area_m2=free, zone0_grid_area_m2=free_grid, **table)
    files = ["zone_areas.csv", "zone_areas.npz"]
    if spec.outputs["plots"]:
        for p in spec.plots or (dict(kind="zone_area", file="zone_areas.png", title=""),):
            files.append(_plot_zone_areas(table, free, p, out).name)
    io.save_json(out / "done.json", dict(config_hash=spec.config_hash, files=files, zone0_area_m2=free, zone0_grid_area_m2=free_grid))
    return dict(table=table, zone0_area_m2=free, zone0_grid_area_m2=free_grid, files=files)


def reach_map(spec: SweepSpec):
    """Kinematic prediction over a grid of tip targets for one blocked joint.

    Returns a dict: ``x (R,)``, ``y (R,)`` grid in m; ``category (R, R)`` int: 0 = outside
    zone 0 (no valid target), 1 = reachable with the lock (the supervisor is predicted to
    re-plan the healthy joints and recover), 2 = unreachable (predicted alarm "can't reach
    the final position", the arm goes to the nearest reachable point); ``optimal_error
    (R, R)`` the exact nearest distance in m (the least final error any supervisor can get,
    0 where reachable). A prediction from exact kinematics, not a simulated result.
    """
    arm, ex = spec.arm, spec.extra
    J = arm.n_joints
    R = float(np.sum(np.asarray(arm.lengths)))
    n = ex["resolution"]
    x = np.linspace(-R, R, n)
    y = np.linspace(-R, R, n)
    pts = np.stack(np.meshgrid(x, y, indexing="xy"), -1).reshape(-1, 2)
    m = np.zeros(J, bool)
    m[ex["joint"] - 1] = True
    t = np.zeros(J)
    t[ex["joint"] - 1] = ex["angle"]
    free = _reachable_fixed(arm, np.zeros((len(pts), J), bool), np.zeros((len(pts), J)), pts)
    _, reach, dist = _nearest_fixed(arm, np.broadcast_to(m, (len(pts), J)), np.broadcast_to(t, (len(pts), J)), pts)
    cat = np.where(~free, 0, np.where(reach, 1, 2))
    dist = np.where(free, dist, np.nan)
    return dict(x=x, y=y, category=cat.reshape(n, n), optimal_error=dist.reshape(n, n), joint=ex["joint"], angle=ex["angle"])


def run_reach_map(spec: SweepSpec, out) -> dict:
    m = reach_map(spec)
    out = Path(out)
    io.save_npz(out / "reach_map.npz", **m)
    X, Y = np.meshgrid(m["x"], m["y"], indexing="xy")
    io.save_csv(out / "reach_map.csv", dict(x=X.ravel(), y=Y.ravel(), category=m["category"].ravel(), optimal_error_m=m["optimal_error"].ravel()))
    files = ["reach_map.npz", "reach_map.csv"]
    if spec.outputs["plots"]:
        for p in spec.plots or (dict(kind="reach_map", file="reach_map.png", title=""),):
            files.append(_plot_reach_map(spec, m, p, out).name)
    counts = {k: int(np.sum(m["category"] == i)) for i, k in enumerate(("outside_zone0", "predicted_recovers", "predicted_alarm"))}
    io.save_json(out / "done.json", dict(config_hash=spec.config_hash, files=files, counts=counts))
    return dict(map=m, counts=counts, files=files)


# ----------------------------------------------------------------------------- plots


YLABELS = {
    "delay_mean_ms": "mean detection delay (ms)", "delay_p50_ms": "median detection delay (ms)", "delay_p95_ms": "p95 detection delay (ms)",
    "detection_rate": "detection rate", "isolation_accuracy": "isolation accuracy", "false_alarm_rate": "false-alarm rate",
    "missed_rate": "missed-detection rate", "final_tip_error_mean_m": "mean final tip error (m)", "isolation_delay_mean_ms": "mean isolation delay (ms)",
    "n": "scenarios", "faulty": "faulty scenarios", "undetectable": "undetectable scenarios", "marginal": "marginal scenarios (signature within the noise of h)",
    "marginal_detection_rate": "detection rate of the marginal scenarios",
    "recovered_rate": f"recovered (< {RECOVER_TOL * 1e3:g} mm, no alarm)", "alarm_rate": "alarm \"can't reach\" rate",
    "excess_error_mean_m": "mean excess error (m)", "optimal_error_mean_m": "mean optimal error (m)", "replanned_rate": "re-planned rate",
    "alarm_correct_rate": "alarm correct rate", "target_reachable_rate": "target in zone 0",
}


def _axis_info(spec, key):
    f = spec.factors[key]
    prefix = f.name if f.section == "scenario" else f"params_{f.name}"
    numeric = not f.per_joint
    vals = f.values[:, 0] if numeric else np.arange(len(f.values))
    labels = [f.label(i) for i in range(len(f.values))]
    unit = (SCENARIO_FACTORS if f.section == "scenario" else PARAM_FACTORS)[f.name][5]
    return prefix, vals, labels, f"{key}" + (f" ({unit})" if unit else ""), numeric


def _mean_over(cells, keys_idx, col):
    """Mean of ``col`` over cells sharing the grid indices ``keys_idx`` (dict prefix->index)."""
    sel = np.ones(len(cells["cell"]), bool)
    for prefix, i in keys_idx.items():
        sel &= cells[f"{prefix}_index"] == i
    v = cells[col][sel]
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def plot_sweep(spec: SweepSpec, cells: dict, out) -> list:
    """The ``[[plot]]`` figures of a simulate sweep from its per-cell table; where a plot
    leaves grid axes unused, each point is the mean over them. Returns the PNG paths."""
    from .plotting import new_figure, save_figure
    paths = []
    for p in spec.plots:
        xp, xv, xl, xname, xnum = _axis_info(spec, p["x"])
        facets = [(None, None)]
        if p["facet"]:
            fp, _, fl, fname, _ = _axis_info(spec, p["facet"])
            facets = [(fp, i) for i in range(len(fl))]
        if p["kind"] == "line":
            groups = [(None, None, None)]
            if p["group"]:
                gp, _, gl, gname, _ = _axis_info(spec, p["group"])
                groups = [(gp, i, gl[i]) for i in range(len(gl))]
            nr, nc = len(p["y"]), len(facets)
            flat = nc == 1  # no facets: the y columns side by side
            if flat:
                nr, nc = 1, nr
            fig, axes = new_figure(nr, nc, figsize=(4.2 * nc + 1.0, 3.2 * nr + 0.8), squeeze=False, sharex=True)
            for r, col in enumerate(p["y"]):
                for c, (fp_, fi) in enumerate(facets):
                    ax = axes[0, r] if flat else axes[r, c]
                    for gp_, gi, glabel in groups:
                        ys = []
                        for xi in range(len(xv)):
                            key = {xp: xi}
                            if gp_:
                                key[gp_] = gi
                            if fp_:
                                key[fp_] = fi
                            ys.append(_mean_over(cells, key, col))
                        ax.plot(xv, ys, marker="o", ms=3, lw=1.2, label=glabel)
                    if not xnum:
                        ax.set_xticks(xv, xl, rotation=30)
                    if p["logx"]:
                        ax.set_xscale("log")
                    if p["logy"]:
                        ax.set_yscale("log")
                    ax.grid(alpha=0.3)
                    if col.endswith(("_rate", "_accuracy")) and not p["logy"]:
                        ax.set_ylim(-0.03, 1.03)
                    if c == 0 or flat:
                        ax.set_ylabel(YLABELS.get(col, col))
                    if flat or r == nr - 1:
                        ax.set_xlabel(xname)
                    if r == 0 and fp_:
                        ax.set_title(f"{p['facet']} = {fl[fi]}", fontsize=10)
            if p["group"]:
                axes[0, 0].legend(title=p["group"], fontsize=8, title_fontsize=8, loc="best")
        else:  # heatmap: x horizontal, group vertical; one row per y column, one column per facet
            gp, gv, gl, gname, gnum = _axis_info(spec, p["group"])
            nr, nc = len(p["y"]), len(facets)
            flat = nc == 1  # no facets: the y columns side by side
            if flat:
                nr, nc = 1, nr
            fig, axes = new_figure(nr, nc, figsize=(4.8 * nc + 0.8, 3.6 * nr + 0.6), squeeze=False)
            for r, col in enumerate(p["y"]):
                for c, (fp_, fi) in enumerate(facets):
                    ax = axes[0, r] if flat else axes[r, c]
                    z = np.full((len(gv), len(xv)), np.nan)
                    for gi in range(len(gv)):
                        for xi in range(len(xv)):
                            key = {xp: xi, gp: gi}
                            if fp_:
                                key[fp_] = fi
                            z[gi, xi] = _mean_over(cells, key, col)
                            if "target_reachable_rate" in cells and _mean_over(cells, key, "target_reachable_rate") == 0:
                                z[gi, xi] = np.nan  # target outside zone 0: no valid target
                    if xnum and gnum:  # numeric axes: cells centred on the grid values
                        ex = lambda v: np.concatenate([[v[0] - (v[1] - v[0]) / 2 if len(v) > 1 else v[0] - 0.5], (v[1:] + v[:-1]) / 2, [v[-1] + (v[-1] - v[-2]) / 2 if len(v) > 1 else v[0] + 0.5]])  # noqa: E731
                        im = ax.pcolormesh(ex(np.asarray(xv, float)), ex(np.asarray(gv, float)), z, shading="flat", cmap="viridis")
                        if spec.factors[p["x"]].name == "target_x" and spec.factors[p["group"]].name == "target_y":
                            ax.set_aspect("equal")
                            ax.plot(0, 0, "k^", ms=6)
                    else:
                        im = ax.pcolormesh(np.arange(len(xv) + 1) - 0.5, np.arange(len(gv) + 1) - 0.5, z, shading="flat", cmap="viridis")
                        step_x, step_g = max(1, len(xv) // 8), max(1, len(gv) // 8)
                        ax.set_xticks(np.arange(len(xv))[::step_x], xl[::step_x], rotation=30)
                        ax.set_yticks(np.arange(len(gv))[::step_g], gl[::step_g])
                    ax.set_xlabel(xname)
                    ax.set_ylabel(gname)
                    if fp_:
                        ax.set_title(f"{p['facet']} = {fl[fi]}", fontsize=10)
                    fig.colorbar(im, ax=ax, label=YLABELS.get(col, col))
        fig.suptitle(p["title"] or f"{spec.name}: {spec.n_scenarios} scenarios, {spec.samples} per cell", fontsize=11)
        paths.append(save_figure(fig, Path(out) / p["file"]))
    return paths


def _plot_zone_areas(table, free, p, out) -> Path:
    from .plotting import new_figure, save_figure
    fig, ax = new_figure(figsize=(6.4, 4.2))
    for j in np.unique(table["joint"]):
        sel = table["joint"] == j
        line, = ax.plot(table["angle_deg"][sel], table["area_m2"][sel], lw=1.6, label=f"J{j} blocked (zone {'I' * j if j < 4 else j})")
        g = sel & np.isfinite(table["grid_area_m2"])
        ax.plot(table["angle_deg"][g], table["grid_area_m2"][g], "x", color=line.get_color(), ms=7)
    ax.axhline(free, color="0.3", ls="--", lw=1, label=f"zone 0 (no fault): {free:.3f} m$^2$")
    ax.set_xlabel("blocking angle $\\theta_{i0}$ (deg)")
    ax.set_ylabel("area of the fault zone (m$^2$)")
    ax.set_ylim(0, free * 1.08)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(p.get("title") or "Fault-zone area vs blocking angle (exact, Green's theorem on the border arcs; x: grid count)", fontsize=9)
    return save_figure(fig, Path(out) / p["file"])


def _plot_reach_map(spec, m, p, out) -> Path:
    from .plotting import new_figure, save_figure
    from matplotlib.colors import ListedColormap

    fig, axes = new_figure(1, 2, figsize=(11.0, 4.6))
    ext = (m["x"][0], m["x"][-1], m["y"][0], m["y"][-1])
    cat = np.where(m["category"] == 0, np.nan, m["category"]).astype(float)
    axes[0].imshow(cat, origin="lower", extent=ext, cmap=ListedColormap(["tab:green", "tab:red"]), vmin=0.5, vmax=2.5, interpolation="nearest")
    axes[0].set_title("green: target reachable with the joint blocked (re-plan, recovers)\nred: alarm \"can't reach the final position\"", fontsize=9)
    im = axes[1].imshow(m["optimal_error"], origin="lower", extent=ext, cmap="magma_r", interpolation="nearest")
    fig.colorbar(im, ax=axes[1], label="least achievable final error (m) = excess-free optimum")
    axes[1].set_title("exact distance to the nearest reachable point", fontsize=9)
    for ax in axes:
        ax.set_xlabel("target x (m)")
        ax.set_ylabel("target y (m)")
        ax.set_aspect("equal")
        ax.plot(0, 0, "k^", ms=6)
    fig.suptitle(p.get("title") or f"KINEMATIC PREDICTION (exact is_reachable / nearest_reachable, not simulated): J{m['joint']} blocked at "
                 f"{np.degrees(m['angle']):.1f} deg ({m['angle']:g} rad); simulated: sweeps/supervisor_map.toml", fontsize=10)
    inside = np.argwhere(m["category"] > 0)
    if inside.size:
        (r0, c0), (r1, c1) = inside.min(0), inside.max(0)
        pad = 2 * (m["x"][1] - m["x"][0])
        for ax in axes:
            ax.set_xlim(m["x"][c0] - pad, m["x"][c1] + pad)
            ax.set_ylim(min(m["y"][r0] - pad, -pad), m["y"][r1] + pad)
    return save_figure(fig, Path(out) / p["file"])
