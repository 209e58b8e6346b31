"""The sweep spec: a TOML file (docs/sweeps.md) parsed and checked into a
``SweepSpec`` of fixed, grid and random factors, before anything runs.

The keys and factor tables are in ``jaxfdi.sweep.schema``, the factors' parsing in
``jaxfdi.sweep.factors``, the summary columns plots may draw in ``jaxfdi.sweep.columns``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from pathlib import Path

import numpy as np

from jaxfdi import io
from jaxfdi._validation import check_choice, check_memory, check_positive_int, check_range, check_seed
from jaxfdi.core.arm import Arm
from jaxfdi.core.plant import DEFAULT_DT
from jaxfdi.plants import PLANTS
from jaxfdi.residuals import check_generator_name
from jaxfdi.sim.params import SimParams, check_outputs, default_params, with_outputs, with_values
from jaxfdi.sim.run import MAX_STEPS, memory_needed
from jaxfdi.sim.supervisor import AMBIGUOUS
from jaxfdi.sweep.columns import SUMMARY_COLUMNS
from jaxfdi.sweep.factors import check_keys, numbers, parse_factors
from jaxfdi.sweep.schema import ARM_KEYS, FORMAT, KINDS, OUTPUT_KEYS, PARAM_FACTORS, PLOT_KEYS, SUPERVISOR_KEYS, SWEEP_KEYS, TOP_KEYS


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
    check_keys("", config, TOP_KEYS)
    head = _parse_sweep_table(config.get("sweep", {}), where, base_dir)
    kind = head["kind"]
    arm_cfg = config.get("arm", {})
    check_keys("arm", arm_cfg, ARM_KEYS)
    arm = Arm(**{k: np.asarray(v, np.float64) for k, v in arm_cfg.items()}) if arm_cfg else Arm()
    fdi_outputs = _parse_outputs(head.pop("outputs"), kind, arm.n_joints)
    outputs = config.get("outputs", {})
    check_keys("outputs", outputs, OUTPUT_KEYS)
    for k in OUTPUT_KEYS:
        if k in outputs and not isinstance(outputs[k], bool):
            raise ValueError(f"outputs.{k} must be true or false, got {outputs[k]!r}")
    factors, extra = {}, {}
    if kind == "simulate":
        for section in ("zone_area", "reach_map"):
            if section in config:
                raise ValueError(f"[{section}] belongs to sweep.kind = '{section}', not '{kind}'")
        factors = parse_factors(config, arm, head["plant"])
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
    check_keys("sweep", sweep, SWEEP_KEYS)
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


def _parse_supervisor(sup) -> dict:
    """``[supervisor]``: ``Supervisor`` fields."""
    check_keys("supervisor", sup, SUPERVISOR_KEYS)
    out = {}
    for k, unit, lo_open in (
        ("speed", "rad/s", True),
        ("min_duration", "s", True),
        ("rigid_min_duration", "s", True),
        ("probe", "rad", False),
        ("probe_period", "s", True),
    ):
        if k in sup:
            check_range(f"supervisor.{k}", numbers(f"supervisor.{k}", sup[k], 1)[0], 0.0, None, lo_open=lo_open, unit=unit)
            out[k] = float(sup[k])
    if "ambiguous" in sup:
        out["ambiguous"] = check_choice("supervisor.ambiguous", sup["ambiguous"], AMBIGUOUS)
    for k, lo in (("period", 1), ("slots", 0)):
        if k in sup:
            v = sup[k]
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"supervisor.{k} must be an integer >= {lo}, got {v!r}")
            out[k] = v
    if "inline" in sup:
        if not isinstance(sup["inline"], bool):
            raise ValueError(f"supervisor.inline must be true or false, got {sup['inline']!r}")
        out["inline"] = sup["inline"]
    return out


def _parse_plot(i, p, factors, kind):
    where = f"plot[{i}]"
    check_keys(where, p, PLOT_KEYS)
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
        check_keys("zone_area", cfg, {"joints", "angles", "grid_check"})
        joints = cfg.get("joints", list(range(1, n + 1)))
        if not isinstance(joints, list) or not joints or any(isinstance(j, bool) or not isinstance(j, int) or not 1 <= j <= n for j in joints):
            raise ValueError(f"zone_area.joints must be a list of joint numbers in [1, {n}], got {joints!r}")
        ang = cfg.get("angles", {"num": 46})
        check_keys("zone_area.angles", ang, {"num"})
        num = check_positive_int("zone_area.angles.num", ang.get("num", 46))
        grid = cfg.get("grid_check", 300)
        if grid != 0:
            grid = check_positive_int("zone_area.grid_check (grid points per axis, 0: off)", grid)
        return dict(joints=joints, num=num, grid_check=grid)
    check_keys("reach_map", cfg, {"joint", "angle", "resolution"})
    joint = cfg.get("joint", 2)
    if isinstance(joint, bool) or not isinstance(joint, int) or not 1 <= joint <= n:
        raise ValueError(f"reach_map.joint must be a joint number in [1, {n}], got {joint!r}")
    angle = cfg.get("angle", 0.5)
    lo, hi = float(np.asarray(arm.lower)[joint - 1]), float(np.asarray(arm.upper)[joint - 1])
    check_range("reach_map.angle", np.asarray(angle, np.float64), lo, hi, unit=f"rad (limits of joint {joint})")
    res = check_positive_int("reach_map.resolution (grid points per axis)", cfg.get("resolution", 121))
    return dict(joint=joint, angle=float(angle), resolution=res)


def cell_params(spec: SweepSpec, param_cell: int = 0) -> SimParams:
    """``SimParams`` of params cell ``param_cell`` (grid index, C-order over the params axes)."""

    idx = np.unravel_index(param_cell, [len(f.values) for f in spec.param_axes]) if spec.param_axes else ()
    chosen = {}
    for f in spec.factors.values():
        if f.section != "params":
            continue
        v = f.values if f.kind == "fixed" else f.values[idx[spec.param_axes.index(f)]]
        chosen[f.name] = v if f.per_joint else v[0]
    for k, v in chosen.items():
        if PARAM_FACTORS[k].integer:
            chosen[k] = int(v)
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
