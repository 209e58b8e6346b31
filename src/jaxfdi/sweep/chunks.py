"""Deterministic chunks of a sweep: the scenarios of chunk ``c`` are a pure function of the
spec and ``c`` (seeded by the chunk's own stream), so resumed and multi-host runs agree.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi import io
from jaxfdi.batching import pad_to
from jaxfdi.core.plant import DEFAULT_GAIN, DEFAULT_TAU
from jaxfdi.dynamics import rigid_arm, with_payload
from jaxfdi.kinematics.reach import nearest_chunked
from jaxfdi.seeds import stream
from jaxfdi.sim.mismatch import mismatched_rigid
from jaxfdi.sim.run import simulate
from jaxfdi.sim.scenarios import make_scenarios, random_goals
from jaxfdi.sim.supervisor import Supervisor
from jaxfdi.sweep.schema import SCENARIO_FACTORS
from jaxfdi.sweep.spec import SweepSpec, cell_params

# from this many chunks a sweep runs the supervisor's solver inside the scan (Supervisor.inline)
INLINE_CHUNKS = 16


def chunk_rows(spec: SweepSpec, chunk: int) -> tuple[int, int, int]:
    """``(param_cell, first, stop)``: chunk ``chunk`` covers scenarios ``first:stop`` of its
    params cell (0-based within the cell; ``stop - first <= chunk_size``)."""
    if not 0 <= chunk < spec.n_chunks:
        raise ValueError(f"chunk index must be in [0, {spec.n_chunks - 1}], got {chunk}")
    p, j = divmod(chunk, spec.chunks_per_param_cell)
    first = j * spec.chunk_size
    return p, first, min(first + spec.chunk_size, spec.per_param_cell)


def factor_values(spec: SweepSpec, scen_cell, rng: np.random.Generator) -> dict:
    """Every scenario factor's value per row: fixed, the grid value of the row's scenario
    cell ``scen_cell (n,)``, or a uniform draw; (n, J) per joint, else (n,)."""
    n, J = len(scen_cell), spec.arm.n_joints
    axes = spec.scenario_axes
    sub = np.unravel_index(scen_cell, [len(f.values) for f in axes]) if axes else ()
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
    return vals


def chunk_scenarios(spec: SweepSpec, chunk: int):
    """The scenarios of one chunk: a pure function of ``(spec, chunk)``.

    Returns:
      ``(scenario, params, columns)``: a ``Scenario`` batch of ``stop - first`` rows (numpy,
      float64), the chunk's ``SimParams``, and per-scenario input columns
      (``index``, ``cell``, ``param_cell``, ``sample``, the factor values, realised onset,
      start and goal).
    """

    p, first, stop = chunk_rows(spec, chunk)
    n = stop - first
    J = spec.arm.n_joints
    C = spec.n_scenario_cells
    s = np.arange(first, stop, dtype=np.int64)
    scen_cell = s % C
    rng = np.random.default_rng(stream(spec.seed, "sweep_chunk", chunk % spec.chunks_per_param_cell))
    vals = factor_values(spec, scen_cell, rng)
    # the draws in this order: start, goal, plant mismatch, noise seeds
    start, goal, target_reachable = start_and_goal(spec, vals, rng, n)
    move_start, duration = vals["move_start"], vals["duration"]
    if "blocking_angle" in vals:
        onset = np.zeros(n)
    elif "onset" in vals:
        onset = vals["onset"]
    else:
        onset = move_start + duration * vals["onset_fraction"]
    plant = plant_draws(spec, vals, rng, n)
    seeds = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
    faults, fault_cols = fault_model(vals, onset, move_start, duration, J)
    scen = make_scenarios(
        start,
        goal,
        move_start=move_start,
        move_duration=duration,
        fault=vals["fault"],
        onset=onset,
        **plant,
        encoder_noise=vals["encoder_noise"],
        gripper_noise=vals["gripper_noise"],
        seed=seeds,
        dt=spec.dt,
        **faults,
    )
    cols = dict(index=p * spec.per_param_cell + s, cell=p * C + scen_cell, param_cell=np.full(n, p, np.int64), sample=s // C)
    input_columns(cols, spec, p, vals, scen, fault_cols, target_reachable)
    return scen, cell_params(spec, p), cols


def start_and_goal(spec: SweepSpec, vals: dict, rng: np.random.Generator, n: int) -> tuple:
    """``(start, goal, target_reachable)``: (n, J) start and goal angles in rad (drawn in the
    joint limits where the sweep does not set them; a blocking angle starts the faulty joints
    there; a tip target's goal is the exact IK nearest the start) and (n,) whether the target
    is in zone 0 (None without a target)."""
    arm = spec.arm
    J = arm.n_joints
    lower, upper = np.asarray(arm.lower), np.asarray(arm.upper)
    start = vals["theta_start"] if "theta_start" in vals else lower + (upper - lower) * rng.random((n, J))
    if "blocking_angle" in vals:
        start = np.where(vals["fault"] > 0, vals["blocking_angle"][:, None], start)
    if "theta_goal" in vals:
        return start, vals["theta_goal"], None
    if "target_x" in vals:
        target = np.stack([vals["target_x"], vals["target_y"]], -1)
        theta, target_reachable, _ = nearest_chunked(arm, np.zeros((n, J), bool), np.zeros((n, J)), target, start)
        return start, np.clip(theta, lower, upper), target_reachable
    return start, random_goals(rng, start, lower, upper, vals["min_move"]), None


def plant_draws(spec: SweepSpec, vals: dict, rng: np.random.Generator, n: int) -> dict:
    """The real joints' ``make_scenarios`` arguments, with the plant/model mismatch
    ``1 + m U(-1, 1)`` drawn per scenario and joint: the rigid arm with the cell's payload
    (kg) and gravity (m/s^2), or the servos' ``tau`` (s) and ``gain``."""
    J = spec.arm.n_joints
    m = vals["mismatch"][:, None]
    if spec.plant == "rigid":
        # the default arm with the payload at the tip, this cell's gravity, mismatch 1 + m U(-1, 1)
        base = with_payload(rigid_arm(), vals["payload"])
        return dict(plant=mismatched_rigid(base, n, lambda: 1.0 + m * rng.uniform(-1.0, 1.0, (n, J)), gravity=vals["gravity"]))
    tau = np.asarray(DEFAULT_TAU) * (1.0 + m * rng.uniform(-1.0, 1.0, (n, J)))
    gain = np.asarray(DEFAULT_GAIN) * (1.0 + m * rng.uniform(-1.0, 1.0, (n, J)))
    return dict(tau=tau, gain=gain)


def input_columns(cols: dict, spec: SweepSpec, param_cell: int, vals: dict, scen, fault_cols: dict, target_reachable) -> None:
    """Adds the per-scenario input columns to ``cols``: the factor values, the params cell's
    grid values (``params_<name>``), the realised onset and fault times, ``target_reachable``
    (with a tip target), start and goal."""
    n = len(cols["index"])
    for key, v in vals.items():
        if key in ("theta_start", "theta_goal"):
            continue
        put_column(cols, key, v)
    if spec.param_axes:  # the params cell's grid values
        pidx = np.unravel_index(param_cell, [len(f.values) for f in spec.param_axes])
        for pf, i in zip(spec.param_axes, pidx):
            v = np.broadcast_to(pf.values[i], (n, len(pf.values[i])))
            put_column(cols, f"params_{pf.name}", v if pf.per_joint else v[:, 0])
    cols["onset_time"] = scen.onset
    for key, v in fault_cols.items():
        put_column(cols, key, v)
    if target_reachable is not None:
        cols["target_reachable"] = target_reachable
    put_column(cols, "theta_start", scen.theta_start)
    put_column(cols, "theta_goal", scen.theta_goal)


def fault_model(vals: dict, onset, move_start, duration, n_joints: int) -> tuple[dict, dict]:
    """The ``make_scenarios`` arguments of the section-5 factors that the sweep sets (only
    those: a sweep without them builds the scenarios it always built) and their realised
    times as columns: ``clear_time`` (per joint, s) and ``sensor_onset_time`` (s).

    ``clear_after`` counts from each joint's start (``onset + stagger``); the sensor faults
    start at ``sensor_onset``, at ``move_start + duration * sensor_onset_fraction``, or by
    default at the actuator onset. Uses no random numbers (the draws are in ``vals``).
    """
    n = len(onset)
    args, cols = {}, {}
    for key in ("stagger", "ramp", "encoder_bias", "encoder_drift"):
        if key in vals:
            args[key] = vals[key]
    if "clear_after" in vals:
        args["clear"] = onset[:, None] + vals.get("stagger", 0.0) + vals["clear_after"]
        cols["clear_time"] = args["clear"]
    if "mix" in vals:
        args["partial"] = np.asarray(vals["mix"]) > 0.5
    if "encoder_stuck" in vals:
        args["encoder_stuck"] = np.asarray(vals["encoder_stuck"]) > 0.5
    encoder = any(k in vals for k in ("encoder_bias", "encoder_drift", "encoder_stuck"))
    gripper = "gripper_bias_x" in vals or "gripper_bias_y" in vals
    if encoder or gripper:
        if "sensor_onset" in vals:
            sensor_onset = np.asarray(vals["sensor_onset"], np.float64)
        elif "sensor_onset_fraction" in vals:
            sensor_onset = move_start + duration * vals["sensor_onset_fraction"]
        else:
            sensor_onset = np.asarray(onset, np.float64)
        sensor_onset = np.broadcast_to(sensor_onset, (n,))
        if encoder:
            args["encoder_onset"] = np.broadcast_to(sensor_onset[:, None], (n, n_joints))
        if gripper:
            args["gripper_bias"] = np.stack([np.broadcast_to(vals.get(f"gripper_bias_{c}", 0.0), (n,)) for c in "xy"], -1)
            args["gripper_onset"] = sensor_onset
        cols["sensor_onset_time"] = sensor_onset.copy()
    return args, cols


def put_column(cols, name, v):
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
            put_column(cols, k, v)
    return cols


def run_chunk(spec: SweepSpec, chunk: int) -> dict:
    """Simulates one chunk, padded to ``chunk_size`` rows (one compiled shape for the whole
    sweep); returns its per-scenario columns (inputs and metrics), padding dropped."""
    return finish_chunk(spec, *start_chunk(spec, chunk))


def start_chunk(spec: SweepSpec, chunk: int, generated=None):
    """Generates (unless ``generated = chunk_scenarios(spec, chunk)`` is given) and
    dispatches one chunk; see :func:`finish_chunk`."""

    scen, params, cols = chunk_scenarios(spec, chunk) if generated is None else generated
    size = len(cols["index"])
    padded = pad_to(scen, spec.chunk_size)
    sup = None
    if spec.supervisor is not None:
        # a long sweep repeats one program: the solver inside the scan pays its compile back
        sup = Supervisor(**({"inline": spec.n_chunks >= INLINE_CHUNKS} | spec.supervisor))
    metrics = simulate(padded, arm=spec.arm, params=params, n_steps=spec.steps, dtype=jnp.dtype(spec.dtype), supervisor=sup)
    return metrics, cols, size


def finish_chunk(spec: SweepSpec, metrics, cols, size) -> dict:

    m = jax.device_get(metrics)
    out = dict(cols)
    out.update({k: v[:size] for k, v in metrics_columns(m).items()})
    return out
