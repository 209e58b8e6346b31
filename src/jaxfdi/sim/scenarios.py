"""Building scenario batches: every field by hand, or a random sampler covering all fault matrices."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from jaxfdi._validation import as_float_array, check_positive, check_positive_int, check_range, check_seed, check_within_limits, numeric_array
from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import PARTIAL_MODELS, Lock, all_fault_matrices
from jaxfdi.core.plant import DEFAULT_DT, DEFAULT_GAIN, DEFAULT_TAU, JointModel, servo_zoh
from jaxfdi.core.sensors import SensorFaults
from jaxfdi.dynamics import FIELDS as RIGID_FIELDS
from jaxfdi.dynamics import RigidArm, check_rigid
from jaxfdi.kinematics.reach import nearest_reachable
from jaxfdi.seeds import stream
from jaxfdi.sim.mismatch import mismatched_plant, moved_centres
from jaxfdi.sim.records import Scenario, check_faults

Range = tuple[float, float]  # (low, high) of a uniform draw


def joints_for_tip(tip: ArrayLike, *, arm: Arm | None = None, current: ArrayLike | None = None) -> np.ndarray:
    """Fault-free inverse kinematics: joint angles (..., J) that put the tip at ``tip (..., 2)`` m,
    the solution nearest ``current`` (default: the middle of the limits). Exact.

    Raises ``ValueError`` for NaN/inf tips, tips beyond the arm's total reach, and tips
    outside the fault-free workspace (the joint limits).
    """

    arm = Arm() if arm is None else arm
    tip = as_float_array("target tip", tip)
    if tip.ndim < 1 or tip.shape[-1] != 2:
        raise ValueError(f"target tip must have shape (..., 2) (x, y in m), got {tip.shape}")
    dist = np.linalg.norm(tip, axis=-1)
    if np.any(dist > arm.reach + 1e-12):
        raise ValueError(f"target tip at {float(dist.max()):.4g} m from the base is outside any conceivable reach (total link length {arm.reach:.4g} m)")
    n = arm.n_joints
    lock = Lock(np.zeros(tip.shape[:-1] + (n,), bool), np.zeros(tip.shape[:-1] + (n,)))
    res = nearest_reachable(arm, lock, tip, current)
    if not np.all(np.asarray(res.reachable)):
        bad = np.argwhere(~np.asarray(res.reachable).reshape(-1))[0, 0]
        raise ValueError(f"target tip {tip.reshape(-1, 2)[bad].tolist()} is outside the fault-free workspace of the arm (joint limits)")
    return np.clip(np.asarray(res.theta, np.float64), arm.lower, arm.upper)


def move_endpoints(
    theta_start: ArrayLike | None, theta_goal: ArrayLike | None, start_tip: ArrayLike | None, goal_tip: ArrayLike | None, arm: Arm | None
) -> tuple[np.ndarray, np.ndarray]:
    """``(start, goal)`` (..., J) rad of ``make_scenarios``: the joint angles given, or those of the
    tips given (m, exact fault-free IK, the goal's solution nearest the start); inside ``arm``'s
    limits when an arm is given (``ValueError`` naming the field)."""
    for name, joints, tip in (("start", theta_start, start_tip), ("goal", theta_goal, goal_tip)):
        if (joints is None) == (tip is None):
            raise ValueError(f"give exactly one of theta_{name} (joint angles) and {name}tip_point (tip position)")
    if start_tip is not None:
        theta_start = joints_for_tip(start_tip, arm=arm)
    if goal_tip is not None:
        theta_goal = joints_for_tip(goal_tip, arm=arm, current=np.broadcast_to(theta_start, np.shape(goal_tip)[:-1] + np.shape(theta_start)[-1:]))
    start = as_float_array("theta_start", theta_start)
    goal = as_float_array("theta_goal", theta_goal)
    if arm is not None:
        check_within_limits("theta_start", start, arm.lower, arm.upper)
        check_within_limits("theta_goal", goal, arm.lower, arm.upper)
    return start, goal


def partial_mix(partial: str | ArrayLike) -> np.ndarray:
    """(...) bool, the ``mix`` field from ``partial``: ``"sticking"`` (False), ``"mix"`` (True,
    eq. 10) or booleans (``ValueError`` for anything else)."""
    if isinstance(partial, str):
        if partial not in PARTIAL_MODELS:
            raise ValueError(f"partial must be one of {', '.join(PARTIAL_MODELS)}, got {partial!r}")
        return np.asarray(partial == "mix")
    mix = numeric_array("partial", partial)
    if mix.dtype != np.bool_:
        raise ValueError(f"partial must be 'sticking', 'mix' or booleans (True: mix), got {partial!r}")
    return mix


def gripper_fields(gripper_bias: ArrayLike, gripper_onset: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """``(gripper_bias (..., 2) m, gripper_onset (...) s)`` checked (an onset may be inf: never)."""
    grip_bias = as_float_array("gripper_bias", gripper_bias)
    if grip_bias.ndim < 1 or grip_bias.shape[-1] != 2:
        raise ValueError(f"gripper_bias must have shape (..., 2) (x, y in m), got {grip_bias.shape}")
    return grip_bias, numeric_array("gripper_onset", gripper_onset).astype(np.float64)


def batch_shape(shapes: list[tuple]) -> tuple:
    """The batch shape the fields' batch ``shapes`` broadcast to (``ValueError`` when they do not)."""
    try:
        return np.broadcast_shapes(*shapes)
    except ValueError as exc:
        raise ValueError(f"scenario fields have shapes that do not broadcast to one batch: {exc}") from exc


def broadcast_plant(plant: JointModel | RigidArm, plant_batch: tuple, batch: tuple, n_joints: int) -> JointModel | RigidArm:
    """``plant`` with its leaves broadcast to ``batch`` (copies): a ``JointModel`` to (batch, J,
    order[, order]), a ``RigidArm`` (checked) to leaves (batch, J) and gravity (batch,)."""
    if isinstance(plant, RigidArm):
        plant = check_rigid(plant, plant_batch)
        leaf = lambda name: np.broadcast_to(getattr(plant, name), batch + np.shape(getattr(plant, name))[len(plant_batch) :]).copy()  # noqa: E731
        return RigidArm(**{name: leaf(name) for name in RIGID_FIELDS}, substeps=plant.substeps)
    j = (n_joints,)
    order = np.shape(plant.b)[-1]
    return JointModel(a=np.broadcast_to(plant.a, batch + j + (order, order)).copy(), b=np.broadcast_to(plant.b, batch + j + (order,)).copy())


# the array fields of a Scenario and (by SensorFaults field) of its sensor faults, as named by make_scenarios
SCENARIO_ARRAYS = tuple("theta_start theta_goal move_start move_duration fault onset encoder_noise gripper_noise stagger clear ramp mix".split())
SENSOR_ARRAYS = {k: f"encoder_{k}" for k in ("onset", "bias", "drift", "stuck")} | {k: k for k in ("gripper_onset", "gripper_bias")}
JOINT_ARRAYS = tuple("theta_start theta_goal fault stagger clear ramp encoder_onset encoder_bias encoder_drift encoder_stuck".split())


def filled_scenario(batch: tuple, n_joints: int, fields: dict, plant: JointModel | RigidArm) -> Scenario:
    """A ``Scenario`` of batch shape ``batch`` from ``fields`` (the checked arrays of
    ``make_scenarios`` by ``Scenario``/``SensorFaults`` field name: ``JOINT_ARRAYS`` (..., J),
    ``gripper_bias`` (..., 2), the rest (...)), each broadcast to its full shape (copies)."""
    shape = lambda name: batch + (n_joints,) if name in JOINT_ARRAYS else batch + (2,) if name == "gripper_bias" else batch  # noqa: E731
    fill = lambda name: np.broadcast_to(fields[name], shape(name)).copy()  # noqa: E731
    sensor = SensorFaults(**{key: fill(name) for key, name in SENSOR_ARRAYS.items()})
    seed = np.broadcast_to(fields["seed"], batch).astype(np.uint32)
    return Scenario(**{name: fill(name) for name in SCENARIO_ARRAYS}, plant=plant, seed=seed, sensor=sensor)


def make_scenarios(
    theta_start: ArrayLike | None = None,
    theta_goal: ArrayLike | None = None,
    *,
    start_tip: ArrayLike | None = None,
    goal_tip: ArrayLike | None = None,
    arm: Arm | None = None,
    move_start: ArrayLike = 0.1,
    move_duration: ArrayLike = 1.5,
    fault: ArrayLike = (0.0, 0.0, 0.0),
    onset: ArrayLike = np.inf,
    tau: ArrayLike = DEFAULT_TAU,
    gain: ArrayLike = DEFAULT_GAIN,
    plant: JointModel | RigidArm | None = None,
    encoder_noise: ArrayLike = 0.0,
    gripper_noise: ArrayLike = 0.0,
    seed: ArrayLike = 0,
    dt: float = DEFAULT_DT,
    stagger: ArrayLike = 0.0,
    clear: ArrayLike = np.inf,
    ramp: ArrayLike = 0.0,
    partial: str | ArrayLike = "sticking",
    encoder_bias: ArrayLike = 0.0,
    encoder_drift: ArrayLike = 0.0,
    encoder_stuck: ArrayLike = False,
    encoder_onset: ArrayLike = np.inf,
    gripper_bias: ArrayLike = (0.0, 0.0),
    gripper_onset: ArrayLike = np.inf,
) -> Scenario:
    """A scenario batch from hand-set fields, broadcast against each other.

    Args:
      theta_start, theta_goal: (..., J) joint angles in rad; or
      start_tip, goal_tip: (..., 2) tip positions in m instead, turned into joint angles by
        exact fault-free IK on ``arm`` (the goal's solution nearest the start).
      move_start, move_duration: (...) minimum-jerk move timing in s.
      fault: (..., J) fault matrix diagonal ``k`` in [0, 1]; onset: (...) ``t_f`` in s.
      tau, gain: (..., J) real DC-servo parameters (s, rad/s/V), discretised at ``dt``;
        or ``plant``: an already discretised ``JointModel`` with leading axes (..., J), or a
        ``RigidArm`` (the coupled arm; leaves (..., J), gravity (...)).
      encoder_noise (rad), gripper_noise (m): (...) sensor noise standard deviations.
      seed: (...) integer noise seeds.
      stagger, clear, ramp: (..., J) s, each joint's actuator fault starts ``stagger`` after
        ``onset``, clears at ``clear`` (inf: never) and ramps up over ``ramp`` (0: abrupt).
      partial: (...) the reading of partial faults, ``"sticking"`` or ``"mix"`` (eq. 10), or bools
        (True: mix).
      encoder_bias (rad), encoder_drift (rad/s), encoder_stuck (bool), encoder_onset (s):
        (..., J) encoder faults; gripper_bias (..., 2) m from gripper_onset (...) s.
    Returns:
      ``Scenario`` with leading axes the broadcast batch shape (numpy float64 arrays).
    """
    start, goal = move_endpoints(theta_start, theta_goal, start_tip, goal_tip, arm)
    fields = dict(theta_start=start, theta_goal=goal, fault=as_float_array("fault", fault))
    n_joints = start.shape[-1]
    for name, value in (("move_start", move_start), ("move_duration", move_duration), ("encoder_noise", encoder_noise), ("gripper_noise", gripper_noise)):
        fields[name] = as_float_array(name, value)
    fields["onset"] = numeric_array("onset", onset).astype(np.float64)  # inf allowed: never
    fields["seed"] = check_seed("seed", seed)
    fields["mix"] = partial_mix(partial)
    joint_fields = dict(
        stagger=as_float_array("stagger", stagger),
        clear=numeric_array("clear", clear).astype(np.float64),
        ramp=as_float_array("ramp", ramp),
        encoder_bias=as_float_array("encoder_bias", encoder_bias),
        encoder_drift=as_float_array("encoder_drift", encoder_drift),
        encoder_stuck=numeric_array("encoder_stuck", encoder_stuck).astype(bool),
        encoder_onset=numeric_array("encoder_onset", encoder_onset).astype(np.float64),
    )
    fields |= joint_fields
    fields["gripper_bias"], fields["gripper_onset"] = gripper_fields(gripper_bias, gripper_onset)
    if plant is None:
        plant = servo_zoh(np.broadcast_to(tau, np.broadcast_shapes(np.shape(tau), (n_joints,))), gain, dt)
    plant_batch = np.shape(plant.lengths)[:-1] if isinstance(plant, RigidArm) else np.shape(plant.b)[:-2]
    per_joint = [fields[k] for k in ("theta_start", "theta_goal", "fault")]
    shapes = [a.shape[:-1] for a in per_joint] + [fields[k].shape for k in ("move_start", "move_duration", "encoder_noise", "gripper_noise", "onset", "seed")]
    shapes += [plant_batch, fields["mix"].shape, fields["gripper_onset"].shape, fields["gripper_bias"].shape[:-1]]
    batch = batch_shape(shapes + [np.shape(a)[:-1] if np.ndim(a) else () for a in joint_fields.values()])
    for name, arr in zip(("theta_start", "theta_goal", "fault"), per_joint):
        if arr.shape[-1] != n_joints:
            raise ValueError(f"{name} must have {n_joints} joints in its last axis, got shape {arr.shape}")
    scen = filled_scenario(batch, n_joints, fields, broadcast_plant(plant, plant_batch, batch, n_joints))
    check_faults(scen, batch, n_joints)
    return scen


def random_goals(rng: np.random.Generator, start: np.ndarray, lower: np.ndarray, upper: np.ndarray, min_move: ArrayLike) -> np.ndarray:
    """Goals uniform inside the limits with every joint at least ``min_move`` rad (scalar or
    (n,)) from ``start (n, J)``, capped at 0.45 of the joint's range so it is always possible;
    by rejection, redrawing only the joints that move too little."""
    span = upper - lower
    need = np.minimum(np.reshape(min_move, (-1, 1)), 0.45 * span)
    goal = lower + span * rng.random(start.shape)
    for _ in range(200):
        short = np.abs(goal - start) < need
        if not short.any():
            break
        goal = np.where(short, lower + span * rng.random(start.shape), goal)
    return goal


def check_sampler_options(
    *,
    mismatch: float,
    encoder_noise: float,
    gripper_noise: float,
    min_move: float,
    duration_range: Range,
    onset_range: Range,
    ranges: dict[str, Range],
    fractions: dict[str, float],
    partial: str,
    encoder_kinds: Sequence[str],
) -> tuple[Range, Range]:
    """The checks of ``sample_scenarios``' options (``ValueError`` naming the option); returns
    ``duration_range`` (s) and ``onset_range`` (fractions of the move) as ``(low, high)``."""
    check_range("mismatch", mismatch, 0.0, 0.9)
    check_range("encoder_noise", encoder_noise, 0.0, None, unit="rad")
    check_range("gripper_noise", gripper_noise, 0.0, None, unit="m")
    check_range("min_move", min_move, 0.0, None, unit="rad")
    lo_d, hi_d = (check_positive("duration_range", d) for d in duration_range)
    if lo_d > hi_d:
        raise ValueError(f"duration_range must be (low, high) with low <= high, got {duration_range}")
    lo_o, hi_o = onset_range
    check_range("onset_range", np.asarray([lo_o, hi_o]), 0.0, 1.0)
    if lo_o > hi_o:
        raise ValueError(f"onset_range must be (low, high) with low <= high, got {onset_range}")
    for name, (lo, hi) in ranges.items():
        check_range(name, np.asarray([lo, hi], np.float64), 0.0, None, lo_open=name == "clear_after_range", unit="")
        if lo > hi:
            raise ValueError(f"{name} must be (low, high) with low <= high, got {ranges[name]}")
    for name, frac in fractions.items():
        check_range(name, frac, 0.0, 1.0)
    if partial not in ("sticking", "mix", "both"):
        raise ValueError(f"partial must be 'sticking', 'mix' or 'both', got {partial!r}")
    unknown = [k for k in encoder_kinds if k not in ENCODER_KINDS]
    if unknown or not len(encoder_kinds):
        raise ValueError(f"encoder_kinds must name some of {', '.join(ENCODER_KINDS)}, got {list(encoder_kinds)!r}")
    return (lo_d, hi_d), (lo_o, hi_o)


def fault_cycle(n: int, n_joints: int, faults: ArrayLike | None, sensor_faults: bool) -> tuple[np.ndarray, np.ndarray, int]:
    """The cycle of cases of ``sample_scenarios``: ``(case (n,), actuator (n, J) k, F)`` with
    case ``i % n_cases``, the ``F`` fault rows first (default all ``2**J`` binary matrices) and
    with ``sensor_faults`` one case per encoder and a gripper case after them (no actuator fault)."""
    faults = all_fault_matrices(n_joints) if faults is None else as_float_array("faults", faults)
    if faults.ndim != 2 or faults.shape[1] != n_joints:
        raise ValueError(f"faults must have shape (F, {n_joints}), got {faults.shape}")
    check_range("faults", faults, 0.0, 1.0)
    n_cases = len(faults) + (n_joints + 1 if sensor_faults else 0)  # the sensor cases follow the fault rows
    case = np.arange(n) % n_cases
    actuator = np.concatenate([faults, np.zeros((n_cases - len(faults), n_joints))])[case]
    return case, actuator, len(faults)


def random_moves(rng: np.random.Generator, n: int, arm: Arm, min_move: float, move_start: float, durations: Range, onsets: Range) -> tuple[np.ndarray, ...]:
    """``(start (n, J) rad, goal (n, J) rad, duration (n,) s, onset (n,) s)``: uniform starts,
    ``random_goals``, ``U(durations)`` s, onsets at ``U(onsets)`` of the move (draws in that order)."""
    lower, upper = np.asarray(arm.lower), np.asarray(arm.upper)
    span = upper - lower
    start = lower + span * rng.random((n, arm.n_joints))
    goal = random_goals(rng, start, lower, upper, min_move)
    duration = rng.uniform(*durations, n)
    onset = move_start + duration * rng.uniform(*onsets, n)
    return start, goal, duration, onset


def actuator_timing(
    rng: np.random.Generator, onset: np.ndarray, actuator: np.ndarray, partial: str, ranges: dict[str, Range], fractions: dict[str, float]
) -> dict:
    """The fuller actuator-fault model of ``sample_scenarios`` as ``make_scenarios`` arguments,
    drawing only what is asked for, in this order: the partial-fault reading (``"both"``: per
    scenario), the stagger (``ranges["stagger_range"]`` s), which faulty joints clear (a fraction
    ``fractions["clear_fraction"]``) and when (``ranges["clear_after_range"]`` s after their start),
    which ramp up (``fractions["incipient_fraction"]``) and over how long (``ranges["ramp_range"]``
    s). ``onset (n,)`` s, ``actuator (n, J)`` k."""
    stagger_range, clear_after_range, ramp_range = ranges["stagger_range"], ranges["clear_after_range"], ranges["ramp_range"]
    clear_fraction, incipient_fraction = fractions["clear_fraction"], fractions["incipient_fraction"]
    n, n_joints = np.shape(actuator)
    extra = {}
    if partial != "sticking":
        extra["partial"] = np.full(n, True) if partial == "mix" else rng.random(n) < 0.5
    if stagger_range[1] > 0:
        extra["stagger"] = rng.uniform(*stagger_range, (n, n_joints))
    if clear_fraction > 0:
        clears = rng.random((n, n_joints)) < clear_fraction
        start_time = onset[:, None] + extra.get("stagger", 0.0)
        extra["clear"] = np.where(clears & (actuator > 0), start_time + rng.uniform(*clear_after_range, (n, n_joints)), np.inf)
    if incipient_fraction > 0:
        ramps = rng.random((n, n_joints)) < incipient_fraction
        extra["ramp"] = np.where(ramps, rng.uniform(*ramp_range, (n, n_joints)), 0.0)
    return extra


def sample_scenarios(
    n: int,
    *,
    seed: int = 0,
    arm: Arm | None = None,
    dt: float = DEFAULT_DT,
    faults: ArrayLike | None = None,
    mismatch: float = 0.05,
    encoder_noise: float = 2e-4,
    gripper_noise: float = 1e-3,
    min_move: float = 0.2,
    move_start: float = 0.1,
    duration_range: Range = (1.0, 2.0),
    onset_range: Range = (0.1, 0.8),
    tau: ArrayLike = DEFAULT_TAU,
    gain: ArrayLike = DEFAULT_GAIN,
    plant: str = "servo",
    rigid: RigidArm | None = None,
    payload: float = 0.0,
    com_mismatch: float = 0.0,
    sensor_faults: bool = False,
    encoder_kinds: Sequence[str] = ("bias", "stuck", "drift"),
    encoder_bias_range: Range = (0.02, 0.08),
    encoder_drift_range: Range = (0.05, 0.2),
    gripper_bias_range: Range = (0.01, 0.03),
    partial: str = "sticking",
    stagger_range: Range = (0.0, 0.0),
    clear_fraction: float = 0.0,
    clear_after_range: Range = (0.2, 0.6),
    incipient_fraction: float = 0.0,
    ramp_range: Range = (0.1, 0.5),
) -> Scenario:
    """A random batch of ``n`` scenarios that cycles through the fault matrices.

    Scenario ``i`` gets fault row ``i % len(faults)`` (default: all ``2**J`` binary fault
    matrices, so every matrix is covered evenly). Start and goal are uniform inside the
    joint limits with every joint moving at least ``min_move`` rad (where the range allows);
    the move lasts ``U(duration_range)`` s from ``move_start``; the onset falls during the
    motion, at a fraction ``U(onset_range)`` of it; the real servo parameters differ from
    the nominal by ``U(-mismatch, mismatch)`` relative; sensor noise as given.

    ``plant="servo"`` (default): decoupled DC servos from ``tau``, ``gain``. ``plant="rigid"``:
    the coupled arm ``rigid`` (default ``jaxfdi.dynamics.rigid_arm()``) carrying ``payload`` kg
    at the tip; its masses, inertias, friction and motor constants (``RIGID_MISMATCH``) differ
    per scenario and joint by the same relative ``mismatch``; ``com_mismatch`` moves the centres
    of mass too, by ``U(-com_mismatch, com_mismatch)`` relative (capped at the link's end),
    drawn from the seed's own stream ``"com_mismatch"`` (``jaxfdi.seeds``): every other draw is
    the same with or without it.

    The fuller fault model of section 5 (all off by default; the draws above stay the same):
    ``sensor_faults`` adds to the cycle one case per encoder (a kind of ``encoder_kinds``
    drawn per case: a bias of ``U(encoder_bias_range)`` rad, a stuck reading, or a drift of
    ``U(encoder_drift_range)`` rad/s, random sign) and one gripper-bias case (``U(gripper_bias_range)``
    m in a random direction), each with the onset rule above and no actuator fault;
    ``partial`` the reading of partial faults (``"sticking"``, ``"mix"`` or ``"both"``, drawn
    per scenario); each joint's actuator fault starts ``U(stagger_range)`` s after the onset;
    a fraction ``clear_fraction`` of the faulty joints clears ``U(clear_after_range)`` s after
    its start; a fraction ``incipient_fraction`` ramps up over ``U(ramp_range)`` s.
    """
    n = check_positive_int("n (number of scenarios)", n)
    arm = Arm() if arm is None else arm
    ranges = dict(encoder_bias_range=encoder_bias_range, encoder_drift_range=encoder_drift_range, gripper_bias_range=gripper_bias_range)
    ranges |= dict(stagger_range=stagger_range, clear_after_range=clear_after_range, ramp_range=ramp_range)
    fractions = dict(clear_fraction=clear_fraction, incipient_fraction=incipient_fraction)
    durations, onsets = check_sampler_options(
        mismatch=mismatch,
        encoder_noise=encoder_noise,
        gripper_noise=gripper_noise,
        min_move=min_move,
        duration_range=duration_range,
        onset_range=onset_range,
        ranges=ranges,
        fractions=fractions,
        partial=partial,
        encoder_kinds=encoder_kinds,
    )
    n_joints = arm.n_joints
    case, actuator, n_rows = fault_cycle(n, n_joints, faults, sensor_faults)
    rng = np.random.default_rng(int(check_seed("seed", seed)))
    start, goal, duration, onset = random_moves(rng, n, arm, min_move, move_start, durations, onsets)
    kind = mismatched_plant(rng, n, n_joints, mismatch, plant, tau, gain, rigid, payload)
    if com_mismatch:
        kind = dict(plant=moved_centres(kind, plant, com_mismatch, np.random.default_rng(stream(seed, "com_mismatch"))))
    seeds = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
    # the fuller fault model draws after everything above, and only what is asked for
    extra = {}
    if sensor_faults:
        extra |= sensor_cases(rng, case - n_rows, n_joints, onset, encoder_kinds, encoder_bias_range, encoder_drift_range, gripper_bias_range)
    extra |= actuator_timing(rng, onset, actuator, partial, ranges, fractions)
    return make_scenarios(
        start,
        goal,
        move_start=move_start,
        move_duration=duration,
        fault=actuator,
        onset=onset,
        **kind,
        encoder_noise=encoder_noise,
        gripper_noise=gripper_noise,
        seed=seeds,
        dt=dt,
        **extra,
    )


ENCODER_KINDS = ("bias", "stuck", "drift")


def sensor_cases(
    rng: np.random.Generator,
    which: np.ndarray,
    n_joints: int,
    onset: np.ndarray,
    kinds: Sequence[str],
    bias_range: Range,
    drift_range: Range,
    gripper_range: Range,
) -> dict:
    """The sensor faults of ``sample_scenarios(sensor_faults=True)``: row ``r`` with ``which[r]``
    in ``0..J-1`` gets a fault on that encoder (a kind of ``kinds``), ``J`` a gripper bias,
    anything else none; each starts at the row's ``onset``."""
    n = len(which)
    rows = np.arange(n)
    enc = (which >= 0) & (which < n_joints)
    joint = np.clip(which, 0, n_joints - 1)
    kind = np.asarray(kinds)[rng.integers(0, len(kinds), n)]
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    bias = np.zeros((n, n_joints))
    drift = np.zeros((n, n_joints))
    stuck = np.zeros((n, n_joints), bool)
    bias[rows, joint] = np.where(enc & (kind == "bias"), sign * rng.uniform(*bias_range, n), 0.0)
    drift[rows, joint] = np.where(enc & (kind == "drift"), sign * rng.uniform(*drift_range, n), 0.0)
    stuck[rows, joint] = enc & (kind == "stuck")
    grip = which == n_joints
    angle = rng.uniform(0.0, 2 * np.pi, n)
    size = np.where(grip, rng.uniform(*gripper_range, n), 0.0)
    enc_onset = np.where(enc[:, None] & (np.arange(n_joints) == joint[:, None]), onset[:, None], np.inf)
    return dict(
        encoder_bias=bias,
        encoder_drift=drift,
        encoder_stuck=stuck,
        encoder_onset=enc_onset,
        gripper_bias=size[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1),
        gripper_onset=np.where(grip, onset, np.inf),
    )


MIXED_KINDS = ("actuator", "encoder", "stuck", "drift", "gripper", "clearing", "double", "none")


def mixed_faults(
    n_per_kind: int,
    *,
    seed: int = 0,
    kinds: Sequence[str] = MIXED_KINDS,
    encoder_bias: float = 0.02,
    encoder_drift_range: Range = (0.05, 0.2),
    gripper_bias_range: Range = (0.01, 0.03),
    clear_after: float = 0.3,
    stagger: float = 0.4,
    **sampler,
) -> tuple[Scenario, np.ndarray]:
    """A batch of ``n_per_kind`` runs of each fault kind of ``kinds`` (``MIXED_KINDS``), in
    that order, for the closed loop's checks: the moves, onsets, mismatch and noise of
    ``sample_scenarios(**sampler)`` and, by kind,

    * ``actuator``: one joint blocked (``k = 1``) for good, the joints in turn;
    * ``encoder``: a bias step of ``encoder_bias`` rad (random sign) on one encoder in turn;
    * ``stuck``: one encoder's reading frozen at its onset, in turn;
    * ``drift``: one encoder drifting at ``U(encoder_drift_range)`` rad/s (random sign), in turn;
    * ``gripper``: a gripper-sensor bias of ``U(gripper_bias_range)`` m in a random direction;
    * ``clearing``: one joint blocked, the jam clearing ``clear_after`` s after its start;
    * ``double``: two joints blocked (the pairs in turn), the second ``stagger`` s after the first;
    * ``none``: fault-free.

    Each fault starts at the row's onset. Returns ``(scenarios, kind of each row (B,) str)``."""
    n_per_kind = check_positive_int("n_per_kind", n_per_kind)
    unknown = [k for k in kinds if k not in MIXED_KINDS]
    if unknown or not kinds:
        raise ValueError(f"kinds must name some of {', '.join(MIXED_KINDS)}, got {list(kinds)!r}")
    check_positive("clear_after (s)", clear_after)
    check_range("stagger", as_float_array("stagger", stagger, ()), 0.0, None, unit="s")
    n = n_per_kind * len(kinds)
    base = sample_scenarios(n, seed=seed, faults=[[0] * (sampler.get("arm") or Arm()).n_joints], **sampler)
    n_joints = np.shape(base.theta_start)[-1]
    rng = np.random.default_rng(stream(seed, "mixed_faults"))
    kind = np.repeat(np.asarray(kinds), n_per_kind)
    i = np.arange(n) % n_per_kind
    joint = i % n_joints
    onset = np.asarray(base.onset, np.float64)
    one = np.arange(n_joints) == joint[:, None]
    pairs = [(a, b) for a in range(n_joints) for b in range(a + 1, n_joints)]
    first, second = np.asarray(pairs)[i % len(pairs)].T
    two = (np.arange(n_joints) == first[:, None]) | (np.arange(n_joints) == second[:, None])
    blocked = np.where((kind == "actuator")[:, None] | (kind == "clearing")[:, None], one, False) | np.where((kind == "double")[:, None], two, False)
    enc = (kind == "encoder")[:, None] & one
    stuck = (kind == "stuck")[:, None] & one
    drifting = (kind == "drift")[:, None] & one
    rate = rng.uniform(*encoder_drift_range, n)
    angle = rng.uniform(0.0, 2 * np.pi, n)
    size = np.where(kind == "gripper", rng.uniform(*gripper_bias_range, n), 0.0)
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    late = (kind == "double")[:, None] & (np.arange(n_joints) == second[:, None])
    actuator_onset = np.where(blocked.any(-1), onset, np.inf)
    scen = make_scenarios(
        np.asarray(base.theta_start),
        np.asarray(base.theta_goal),
        move_start=np.asarray(base.move_start),
        move_duration=np.asarray(base.move_duration),
        fault=blocked.astype(np.float64),
        onset=actuator_onset,
        stagger=np.where(late, stagger, 0.0),
        clear=np.where((kind == "clearing")[:, None] & one, onset[:, None] + clear_after, np.inf),
        plant=base.plant,
        encoder_noise=np.asarray(base.encoder_noise),
        gripper_noise=np.asarray(base.gripper_noise),
        seed=np.asarray(base.seed),
        encoder_bias=np.where(enc, sign[:, None] * encoder_bias, 0.0),
        encoder_drift=np.where(drifting, (sign * rate)[:, None], 0.0),
        encoder_stuck=stuck,
        encoder_onset=np.where(enc | stuck | drifting, onset[:, None], np.inf),
        gripper_bias=size[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1),
        gripper_onset=np.where(kind == "gripper", onset, np.inf),
    )
    return scen, kind


def first_fault_time(scen: Scenario) -> np.ndarray:
    """The start (B,) in s of each row's first fault, actuator (``onset + stagger`` of a joint
    with ``k > 0``), encoder or gripper sensor; ``inf`` for a fault-free row."""
    a = lambda x: np.asarray(x, np.float64)  # noqa: E731
    sf = scen.sensor
    actuator = np.where(a(scen.fault) > 0, a(scen.onset)[..., None] + a(scen.stagger), np.inf).min(-1)
    active = (a(sf.bias) != 0) | (a(sf.drift) != 0) | np.asarray(sf.stuck, bool)
    encoder = np.where(active, a(sf.onset), np.inf).min(-1)
    gripper = np.where(np.any(a(sf.gripper_bias) != 0, -1), a(sf.gripper_onset), np.inf)
    return np.minimum(np.minimum(actuator, encoder), gripper)
