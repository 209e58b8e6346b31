"""Building scenario batches: every field by hand, or a random sampler covering all fault matrices."""

from __future__ import annotations

import numpy as np

from jaxfdi._validation import as_float_array, check_positive, check_positive_int, check_range, check_seed, check_within_limits, numeric_array
from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import PARTIAL_MODELS, Lock, all_fault_matrices
from jaxfdi.core.plant import DEFAULT_DT, DEFAULT_GAIN, DEFAULT_TAU, JointModel, servo_zoh
from jaxfdi.core.sensors import SensorFaults
from jaxfdi.dynamics import FIELDS as RIGID_FIELDS
from jaxfdi.dynamics import RigidArm, check_rigid, rigid_arm, with_payload
from jaxfdi.kinematics.reach import nearest_reachable
from jaxfdi.sim.types import Scenario, check_faults


def joints_for_tip(tip, *, arm: Arm | None = None, current=None) -> np.ndarray:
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


def make_scenarios(
    theta_start=None,
    theta_goal=None,
    *,
    start_tip=None,
    goal_tip=None,
    arm: Arm | None = None,
    move_start=0.1,
    move_duration=1.5,
    fault=(0.0, 0.0, 0.0),
    onset=np.inf,
    tau=DEFAULT_TAU,
    gain=DEFAULT_GAIN,
    plant: JointModel | RigidArm | None = None,
    encoder_noise=0.0,
    gripper_noise=0.0,
    seed=0,
    dt: float = DEFAULT_DT,
    stagger=0.0,
    clear=np.inf,
    ramp=0.0,
    partial: str = "sticking",
    encoder_bias=0.0,
    encoder_drift=0.0,
    encoder_stuck=False,
    encoder_onset=np.inf,
    gripper_bias=(0.0, 0.0),
    gripper_onset=np.inf,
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
    fault = as_float_array("fault", fault)
    n_joints = start.shape[-1]
    per_joint = [start, goal, fault]
    scalars = [
        as_float_array(n, v)
        for n, v in (("move_start", move_start), ("move_duration", move_duration), ("encoder_noise", encoder_noise), ("gripper_noise", gripper_noise))
    ]
    onset = numeric_array("onset", onset).astype(np.float64)  # inf allowed: never
    seed = check_seed("seed", seed)
    if isinstance(partial, str):
        if partial not in PARTIAL_MODELS:
            raise ValueError(f"partial must be one of {', '.join(PARTIAL_MODELS)}, got {partial!r}")
        mix = np.asarray(partial == "mix")
    else:
        mix = numeric_array("partial", partial)
        if mix.dtype != np.bool_:
            raise ValueError(f"partial must be 'sticking', 'mix' or booleans (True: mix), got {partial!r}")
    extra_joint = dict(
        stagger=as_float_array("stagger", stagger),
        clear=numeric_array("clear", clear).astype(np.float64),
        ramp=as_float_array("ramp", ramp),
        encoder_bias=as_float_array("encoder_bias", encoder_bias),
        encoder_drift=as_float_array("encoder_drift", encoder_drift),
        encoder_stuck=numeric_array("encoder_stuck", encoder_stuck).astype(bool),
        encoder_onset=numeric_array("encoder_onset", encoder_onset).astype(np.float64),
    )
    grip_bias = as_float_array("gripper_bias", gripper_bias)
    if grip_bias.ndim < 1 or grip_bias.shape[-1] != 2:
        raise ValueError(f"gripper_bias must have shape (..., 2) (x, y in m), got {grip_bias.shape}")
    grip_onset = numeric_array("gripper_onset", gripper_onset).astype(np.float64)
    if plant is None:
        plant = servo_zoh(np.broadcast_to(tau, np.broadcast_shapes(np.shape(tau), (n_joints,))), gain, dt)
    rigid = isinstance(plant, RigidArm)
    plant_batch = np.shape(plant.lengths)[:-1] if rigid else np.shape(plant.b)[:-2]
    try:
        joint_batches = [np.shape(a)[:-1] if np.ndim(a) else () for a in extra_joint.values()]
        batch = np.broadcast_shapes(
            *(a.shape[:-1] for a in per_joint),
            *(s.shape for s in scalars),
            onset.shape,
            seed.shape,
            plant_batch,
            mix.shape,
            grip_onset.shape,
            grip_bias.shape[:-1],
            *joint_batches,
        )
    except ValueError as exc:
        raise ValueError(f"scenario fields have shapes that do not broadcast to one batch: {exc}") from exc
    for name, arr in zip(("theta_start", "theta_goal", "fault"), per_joint):
        if arr.shape[-1] != n_joints:
            raise ValueError(f"{name} must have {n_joints} joints in its last axis, got shape {arr.shape}")
    j = (n_joints,)
    if rigid:
        plant = check_rigid(plant, plant_batch)
        leaf = lambda name: np.broadcast_to(getattr(plant, name), batch + np.shape(getattr(plant, name))[len(plant_batch) :]).copy()  # noqa: E731
        plant = RigidArm(**{name: leaf(name) for name in RIGID_FIELDS}, substeps=plant.substeps)
    else:
        order = np.shape(plant.b)[-1]
        plant = JointModel(a=np.broadcast_to(plant.a, batch + j + (order, order)).copy(), b=np.broadcast_to(plant.b, batch + j + (order,)).copy())
    scen = Scenario(
        theta_start=np.broadcast_to(start, batch + j).copy(),
        theta_goal=np.broadcast_to(goal, batch + j).copy(),
        move_start=np.broadcast_to(scalars[0], batch).copy(),
        move_duration=np.broadcast_to(scalars[1], batch).copy(),
        fault=np.broadcast_to(fault, batch + j).copy(),
        onset=np.broadcast_to(onset, batch).copy(),
        plant=plant,
        encoder_noise=np.broadcast_to(scalars[2], batch).copy(),
        gripper_noise=np.broadcast_to(scalars[3], batch).copy(),
        seed=np.broadcast_to(seed, batch).astype(np.uint32),
        stagger=np.broadcast_to(extra_joint["stagger"], batch + j).copy(),
        clear=np.broadcast_to(extra_joint["clear"], batch + j).copy(),
        ramp=np.broadcast_to(extra_joint["ramp"], batch + j).copy(),
        mix=np.broadcast_to(mix, batch).copy(),
        sensor=SensorFaults(
            onset=np.broadcast_to(extra_joint["encoder_onset"], batch + j).copy(),
            bias=np.broadcast_to(extra_joint["encoder_bias"], batch + j).copy(),
            drift=np.broadcast_to(extra_joint["encoder_drift"], batch + j).copy(),
            stuck=np.broadcast_to(extra_joint["encoder_stuck"], batch + j).copy(),
            gripper_onset=np.broadcast_to(grip_onset, batch).copy(),
            gripper_bias=np.broadcast_to(grip_bias, batch + (2,)).copy(),
        ),
    )
    check_faults(scen, batch, n_joints)
    return scen


# the RigidArm fields that differ per scenario by the plant mismatch of sample_scenarios
RIGID_MISMATCH = ("masses", "inertia", "viscous", "coulomb", "torque_constant", "resistance", "back_emf")


def mismatched_rigid(base: RigidArm, n: int, factor, gravity=None) -> RigidArm:
    """``n`` coupled arms (leaves (n, J), gravity (n,)) from ``base`` (leaves (J,) or (n, J)):
    each field of ``RIGID_MISMATCH`` times ``factor()``, an (n, J) array of relative factors
    drawn once per field in that order; ``gravity`` (n,) m/s^2 replaces the base's."""
    leaves = {k: np.broadcast_to(np.asarray(getattr(base, k), np.float64), (n, base.n_joints)).copy() for k in RIGID_FIELDS if k != "gravity"}
    leaves["gravity"] = np.broadcast_to(np.asarray(base.gravity if gravity is None else gravity, np.float64), (n,)).copy()
    for k in RIGID_MISMATCH:
        leaves[k] = leaves[k] * factor()
    leaves["com"] = np.minimum(leaves["com"], leaves["lengths"])  # a payload at the tip may put it there
    return RigidArm(**leaves, substeps=base.substeps)


def random_goals(rng: np.random.Generator, start, lower, upper, min_move) -> np.ndarray:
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


def sample_scenarios(
    n: int,
    *,
    seed: int = 0,
    arm: Arm | None = None,
    dt: float = DEFAULT_DT,
    faults=None,
    mismatch: float = 0.05,
    encoder_noise: float = 2e-4,
    gripper_noise: float = 1e-3,
    min_move: float = 0.2,
    move_start: float = 0.1,
    duration_range=(1.0, 2.0),
    onset_range=(0.1, 0.8),
    tau=DEFAULT_TAU,
    gain=DEFAULT_GAIN,
    plant: str = "servo",
    rigid: RigidArm | None = None,
    payload: float = 0.0,
    sensor_faults: bool = False,
    encoder_kinds=("bias", "stuck", "drift"),
    encoder_bias_range=(0.02, 0.08),
    encoder_drift_range=(0.05, 0.2),
    gripper_bias_range=(0.01, 0.03),
    partial: str = "sticking",
    stagger_range=(0.0, 0.0),
    clear_fraction: float = 0.0,
    clear_after_range=(0.2, 0.6),
    incipient_fraction: float = 0.0,
    ramp_range=(0.1, 0.5),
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
    per scenario and joint by the same relative ``mismatch``.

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
    ranges = dict(encoder_bias_range=encoder_bias_range, encoder_drift_range=encoder_drift_range, gripper_bias_range=gripper_bias_range)
    ranges |= dict(stagger_range=stagger_range, clear_after_range=clear_after_range, ramp_range=ramp_range)
    for name, (lo, hi) in ranges.items():
        check_range(name, np.asarray([lo, hi], np.float64), 0.0, None, lo_open=name == "clear_after_range", unit="")
        if lo > hi:
            raise ValueError(f"{name} must be (low, high) with low <= high, got {ranges[name]}")
    for name, frac in (("clear_fraction", clear_fraction), ("incipient_fraction", incipient_fraction)):
        check_range(name, frac, 0.0, 1.0)
    if partial not in ("sticking", "mix", "both"):
        raise ValueError(f"partial must be 'sticking', 'mix' or 'both', got {partial!r}")
    unknown = [k for k in encoder_kinds if k not in ENCODER_KINDS]
    if unknown or not len(encoder_kinds):
        raise ValueError(f"encoder_kinds must name some of {', '.join(ENCODER_KINDS)}, got {list(encoder_kinds)!r}")
    n_joints = arm.n_joints
    faults = all_fault_matrices(n_joints) if faults is None else as_float_array("faults", faults)
    if faults.ndim != 2 or faults.shape[1] != n_joints:
        raise ValueError(f"faults must have shape (F, {n_joints}), got {faults.shape}")
    check_range("faults", faults, 0.0, 1.0)
    n_cases = len(faults) + (n_joints + 1 if sensor_faults else 0)  # the sensor cases follow the fault rows
    case = np.arange(n) % n_cases
    actuator = np.concatenate([faults, np.zeros((n_cases - len(faults), n_joints))])[case]

    rng = np.random.default_rng(int(check_seed("seed", seed)))
    lower, upper = np.asarray(arm.lower), np.asarray(arm.upper)
    span = upper - lower
    start = lower + span * rng.random((n, n_joints))
    goal = random_goals(rng, start, lower, upper, min_move)
    duration = rng.uniform(lo_d, hi_d, n)
    onset = move_start + duration * rng.uniform(lo_o, hi_o, n)
    rel = lambda: 1.0 + rng.uniform(-mismatch, mismatch, (n, n_joints))  # noqa: E731
    if plant not in ("servo", "rigid"):
        raise ValueError(f"plant must be 'servo' or 'rigid', got {plant!r}")
    if plant == "rigid":
        base = with_payload(check_rigid(rigid_arm() if rigid is None else rigid), payload)
        if base.n_joints != n_joints:
            raise ValueError(f"rigid has {base.n_joints} joints; the arm has {n_joints}")
        kind = dict(plant=mismatched_rigid(base, n, rel))
    else:
        check_range("payload", payload, 0.0, 0.0, unit="kg (only the rigid plant carries one)")
        kind = dict(tau=np.asarray(tau) * rel(), gain=np.asarray(gain) * rel())
    seeds = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
    # the fuller fault model draws after everything above, and only what is asked for
    extra = {}
    if sensor_faults:
        extra |= sensor_cases(rng, case - len(faults), n_joints, onset, encoder_kinds, encoder_bias_range, encoder_drift_range, gripper_bias_range)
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


def sensor_cases(rng, which, n_joints: int, onset, kinds, bias_range, drift_range, gripper_range) -> dict:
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
