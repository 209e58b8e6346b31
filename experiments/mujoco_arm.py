"""MuJoCo as an independent source of recordings: the planar 3-link arm of a ``RigidArm`` as
MJCF, and a closed-loop recorder that drives it with jaxfdi's own PI controller and writes
``jaxfdi.data.Recording``s, blocked joints and encoder biases included.

    python experiments/mujoco_arm.py --out DIR [--n 8] [--seed 0]   # fault-free CSV logs of the true arm

The model (``mjcf``). Link ``i`` is a body whose hinge joint turns about z, placed at the end
of link ``i-1`` along that link's x axis: MuJoCo's chain of hinges measures each angle from the
parent link, which is jaxfdi's relative ``theta_i``. Gravity is ``-rigid.gravity`` along y (the
vertical plane of ``jaxfdi.dynamics``). Each body's ``inertial`` holds the link's mass at
``com_i`` along x and the inertia about the centre of mass: ``Izz = rigid.inertia``; for hinges
about z in the x-y plane the other two principal moments act on nothing, and MuJoCo's triangle
inequality (``Ixx + Iyy >= Izz``) refuses small ones, so both equal ``Izz``. Joint
``armature`` is ``rigid.armature`` (MuJoCo adds it to the mass-matrix diagonal, as jaxfdi
does), ``damping`` the viscous friction, ``frictionloss`` the Coulomb friction (a constraint on
the joint velocity: exact dry friction where jaxfdi has ``coulomb tanh(omega / coulomb_width)``).
The motor of joint ``j`` is a ``general`` actuator with ``gainprm = k_u`` and an affine bias
``biasprm = (0, 0, -k_omega)``: force ``k_u u - k_omega qdot`` with ``k_u = r kt / R``
(N m/V) and ``k_omega = r^2 kt ke / R`` (N m s/rad), ``jaxfdi.dynamics.motor_torque``'s DC
motor. A site ``gripper`` marks the tip of link 3. The time step is ``dt / 2`` (0.5 ms at the
1 ms samples: jaxfdi's default two RK4 sub-steps per sample) with MuJoCo's RK4 integrator.

The brake (a blocked joint). One MuJoCo ``joint`` equality per joint fixes that joint to a
constant; all are inactive in the model. At the onset sample the recorder writes the joint's
angle of that sample into the constraint's ``eq_data`` (each run has its own ``MjModel`` copy)
and activates it (``MjData.eq_active``) before the step. Why this brake: the holding torque is
MuJoCo's constraint force, solved with the rest of the dynamics and coupled through the mass
matrix, so nothing about the lock is assumed beyond its stiffness. ``solref = (1 ms, 1)`` (a
critically damped time constant of two time steps, the shortest MuJoCo takes unclamped) and
``solimp = 0.9999`` (nearly hard): a joint caught at speed ``v`` overshoots its onset angle by
about ``v`` times 0.37 ms (0.74 mrad at 2 rad/s), is back within 1e-6 rad after 10 ms and holds
against the PI's saturated 12 V drive to about 1e-7 rad (``tests/integration/test_mujoco_arm.py``
checks the bounds). jaxfdi's own brake is an ideal impulse at
the start of the sample; this one is a stiff physical one that engages over about a millisecond.

The recorder (``record``). Per sample ``n`` (1 kHz), in the order of ``jaxfdi.sim.loop``: the
encoder readings ``y_n = q_n + noise (+ bias from its onset)``; the set point ``v_n`` of the
scenario's quintic move (``jaxfdi.core.control.quintic_coefficients`` / ``quintic_eval`` from
rest, written here in numpy); the command ``u_n`` of jaxfdi's PI law with saturation and clamping
anti-windup (``jaxfdi.core.control.pi_control``, the same law in numpy, float64); ``u_n`` held
over the sample as ``ctrl`` for both MuJoCo steps. Recorded: ``t`` (s), ``u`` (V), ``tau`` (N m,
the actuator force MuJoCo applies at the sample instant, read from an ``actuatorfrc`` sensor: RK4
evaluates sensors at the start of a step only), ``y`` (rad), ``x_g`` (m, the ``gripper`` site's
x, y from a ``framepos`` sensor at the sample instant, plus the gripper sensor's noise) and the
fault labels (``fault``: 1 on a blocked joint from its onset sample, else 0; an encoder bias is
a sensor fault, not an actuator's, and has no label). Runs come from a ``jaxfdi.Scenario`` batch
(``jaxfdi.sample_scenarios``, ``make_scenarios``, ``mixed_faults``): its start and goal angles,
move timing, blocked joints (``fault = 1``) and onset, encoder and gripper noise, seeds and
encoder biases; its plant is ignored (MuJoCo's arm is the plant). Each run draws its noise from
its own ``numpy`` generator seeded by its scenario seed (the same recording in any batch). The
loop runs over samples outside and the batch's ``MjData`` inside, in chunks of runs: about
25 us per run and sample on one core of a 2-core AMD EPYC (``mj_step`` itself is most of it).

The true arm of the study (``true_arm``): every mechanical and motor field 5-25 % off
``jaxfdi.dynamics.rigid_arm()``'s defaults (``TRUE_FACTORS``), lengths, gravity, gear ratios,
winding resistances and the Coulomb width as the defaults (what ``jaxfdi.identify.fit_rigid``
takes as known).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
from pathlib import Path

import mujoco
import numpy as np

import jaxfdi
from jaxfdi.core.control import PIGains
from jaxfdi.data import Recording, recording_columns
from jaxfdi.dynamics import FIELDS, RigidArm, check_rigid, rigid_arm

DT = 1e-3  # s, the sample time
SUBSTEPS = 2  # MuJoCo steps per sample: timestep dt / 2
BRAKE_SOLREF = (0.001, 1.0)  # s, damping ratio: 2 time steps, critically damped
BRAKE_SOLIMP = (0.9999, 0.9999, 0.001)  # impedance: a nearly hard constraint
CHUNK = 256  # runs stepped together (their noise is drawn up front: memory ~ CHUNK x N)

# the true arm: factors on rigid_arm()'s defaults, 5-25 % off on every field the fit can see
TRUE_FACTORS = dict(
    masses=(1.10, 0.90, 1.10),
    com=(0.90, 1.05, 0.90),
    inertia=(1.08, 0.94, 1.10),
    armature=(1.10, 0.90, 1.10),
    viscous=(1.25, 0.80, 1.20),
    coulomb=(1.17, 0.85, 1.20),
    torque_constant=(1.10, 0.92, 1.15),
    back_emf=(0.92, 1.12, 1.08),
)


def true_arm() -> RigidArm:
    """The arm the recordings come from: ``rigid_arm()`` with every field of ``TRUE_FACTORS``
    scaled by its factors (5-25 % off), checked."""
    nominal = rigid_arm()
    return rigid_arm(**{f: np.asarray(getattr(nominal, f), np.float64) * np.asarray(k) for f, k in TRUE_FACTORS.items()})


def motor_gains(rigid: RigidArm) -> tuple[np.ndarray, np.ndarray]:
    """``(k_u (J,) N m/V, k_omega (J,) N m s/rad)``: the actuator force ``k_u u - k_omega qdot``
    of ``jaxfdi.dynamics.motor_torque``, ``k_u = r kt / R``, ``k_omega = r^2 kt ke / R``."""
    g, kt, res, ke = (np.asarray(getattr(rigid, f), np.float64) for f in ("gear", "torque_constant", "resistance", "back_emf"))
    k_u = g * kt / res
    return k_u, k_u * g * ke


def num(x) -> str:
    """A float as MJCF text, exactly (the shortest repr that reads back the same double)."""
    return repr(float(x))


def mjcf(rigid: RigidArm, dt: float = DT) -> str:
    """The MJCF of the planar arm ``rigid`` (the module docstring: frames, inertias, friction,
    motors, brakes, sensors), time step ``dt / SUBSTEPS`` s with RK4. Only J = 3 joints."""
    rigid = check_rigid(rigid)
    if rigid.n_joints != 3:
        raise ValueError(f"mjcf: a 3-link arm, got {rigid.n_joints} joints")
    f = {name: np.asarray(getattr(rigid, name), np.float64) for name in FIELDS}
    k_u, k_w = motor_gains(rigid)
    bodies, close = [], []
    for j in range(3):
        pos = "0 0 0" if j == 0 else f"{num(f['lengths'][j - 1])} 0 0"
        izz = num(f["inertia"][j])
        bodies.append(
            f'{"  " * j}<body name="link{j + 1}" pos="{pos}">\n'
            f'{"  " * j}  <joint name="j{j + 1}" type="hinge" axis="0 0 1" armature="{num(f["armature"][j])}" '
            f'damping="{num(f["viscous"][j])}" frictionloss="{num(f["coulomb"][j])}"/>\n'
            f'{"  " * j}  <inertial pos="{num(f["com"][j])} 0 0" mass="{num(f["masses"][j])}" diaginertia="{izz} {izz} {izz}"/>\n'
            f'{"  " * j}  <geom type="capsule" fromto="0 0 0 {num(f["lengths"][j])} 0 0" size="0.02" contype="0" conaffinity="0"/>'
        )
        close.append(f"{'  ' * j}</body>")
    site = f'{"  " * 3}<site name="gripper" pos="{num(f["lengths"][2])} 0 0"/>'
    chain = "\n".join(bodies + [site] + close[::-1])
    chain = "\n".join("    " + line for line in chain.split("\n"))
    actuators = "\n".join(
        f'    <general name="m{j + 1}" joint="j{j + 1}" gainprm="{num(k_u[j])}" biastype="affine" biasprm="0 0 {num(-k_w[j])}"/>' for j in range(3)
    )
    solref, solimp = " ".join(map(num, BRAKE_SOLREF)), " ".join(map(num, BRAKE_SOLIMP))
    brakes = "\n".join(f'    <joint name="brake{j + 1}" joint1="j{j + 1}" active="false" solref="{solref}" solimp="{solimp}"/>' for j in range(3))
    sensors = "\n".join(f'    <actuatorfrc actuator="m{j + 1}"/>' for j in range(3)) + '\n    <framepos objtype="site" objname="gripper"/>'
    return f"""<mujoco model="jaxfdi_arm3">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{num(dt / SUBSTEPS)}" integrator="RK4" gravity="0 {num(-f["gravity"])} 0">
    <flag contact="disable"/>
  </option>
  <worldbody>
{chain}
  </worldbody>
  <actuator>
{actuators}
  </actuator>
  <equality>
{brakes}
  </equality>
  <sensor>
{sensors}
  </sensor>
</mujoco>
"""


def build(rigid: RigidArm, dt: float = DT) -> mujoco.MjModel:
    """The compiled ``MjModel`` of ``mjcf(rigid, dt)``."""
    return mujoco.MjModel.from_xml_string(mjcf(rigid, dt))


def mass_matrix(model: mujoco.MjModel, theta) -> np.ndarray:
    """MuJoCo's dense joint-space mass matrix (3, 3) kg m^2 at ``theta (3,)`` rad (``mj_fullM``)."""
    data = mujoco.MjData(model)
    data.qpos[:] = theta
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    if hasattr(data, "qM"):  # MuJoCo 3.3 takes the packed matrix, 3.17 the MjData
        mujoco.mj_fullM(model, full, data.qM)
    else:
        mujoco.mj_fullM(model, data, full)
    return full


def open_loop(model: mujoco.MjModel, theta0, omega0, u, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's arm from ``(theta0, omega0) (3,)`` (rad, rad/s) under voltages ``u (N, 3)`` V,
    each held over one sample of ``dt`` s (``dt / model.opt.timestep`` steps). Returns
    ``(theta, omega)``, each (N + 1, 3), row 0 the start."""
    steps = int(round(dt / model.opt.timestep))
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = theta0, omega0
    u = np.asarray(u, np.float64)
    theta, omega = np.zeros((len(u) + 1, 3)), np.zeros((len(u) + 1, 3))
    theta[0], omega[0] = theta0, omega0
    for n, un in enumerate(u):
        data.ctrl[:] = un
        mujoco.mj_step(model, data, steps)
        theta[n + 1], omega[n + 1] = data.qpos, data.qvel
    return theta, omega


def quintic_setpoints(start, goal, t0, duration, t) -> np.ndarray:
    """``jaxfdi.core.control.quintic_move`` from rest to rest in numpy: set points (B, J) rad at
    time ``t`` () s of moves ``start, goal (B, J)`` rad from ``t0 (B,)`` s over ``duration (B,)`` s,
    by the coefficients and Horner evaluation of ``quintic_coefficients`` / ``quintic_eval``."""
    d = goal - start
    c3, c4, c5 = 10.0 * d, -15.0 * d, 6.0 * d  # rate = accel = 0 at the start
    s = np.clip((t - t0) / duration, 0.0, 1.0)[:, None]
    zero = np.zeros_like(start)
    return start + s * (zero + s * (zero + s * (c3 + s * (c4 + s * c5))))


def pi_step(gains: PIGains, error: np.ndarray, integral: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``jaxfdi.core.control.pi_control`` in numpy: ``(u (B, J) V, z_next (B, J) rad s)`` for
    errors ``v - y`` and integrals (B, J), saturated at ``u_max`` with clamping anti-windup."""
    kp, ki, u_max = (np.asarray(x, np.float64) for x in (gains.kp, gains.ki, gains.u_max))
    unsat = kp * error + ki * integral
    u = np.clip(unsat, -u_max, u_max)
    winding = ((unsat > u_max) & (error > 0)) | ((unsat < -u_max) & (error < 0))
    return u, integral + np.where(winding, 0.0, dt * error)


@dataclasses.dataclass(frozen=True)
class Runs:
    """What the recorder needs of a scenario batch of ``B`` runs, as numpy float64.

    Attributes:
      start, goal: (B, J) rad; move_start, duration: (B,) s; blocked: (B, J) bool, the joints
      locked from ``onset`` (B,) s; encoder_noise (B,) rad, gripper_noise (B,) m; seed (B,);
      bias (B, J) rad from bias_onset (B, J) s.
    """

    start: np.ndarray
    goal: np.ndarray
    move_start: np.ndarray
    duration: np.ndarray
    blocked: np.ndarray
    onset: np.ndarray
    encoder_noise: np.ndarray
    gripper_noise: np.ndarray
    seed: np.ndarray
    bias: np.ndarray
    bias_onset: np.ndarray


def runs_of(scenarios) -> Runs:
    """The ``Runs`` of a ``jaxfdi.Scenario`` batch (B, ...). What MuJoCo's recorder does not
    model is refused (``ValueError`` naming the field): partial faults (``fault`` other than 0
    or 1), staggered, clearing or ramped faults, the mix reading, encoder drifts or stuck
    encoders, gripper biases."""
    a = lambda x: np.asarray(x, np.float64)  # noqa: E731
    sc, sf = scenarios, scenarios.sensor
    fault = a(sc.fault)
    if fault.ndim != 2 or fault.shape[1] != 3:
        raise ValueError(f"scenarios: a batch of 3-joint runs, got fault of shape {fault.shape}")
    if np.any((fault != 0) & (fault != 1)):
        raise ValueError("scenarios.fault: only blocked joints (k = 1) or healthy ones (k = 0); MuJoCo's brake has no partial fault")
    unsupported = dict(
        stagger=np.any(a(sc.stagger) != 0),
        clear=np.any(np.isfinite(a(sc.clear))),
        ramp=np.any(a(sc.ramp) != 0),
        mix=np.any(np.asarray(sc.mix, bool) & np.any(fault > 0, -1)),
        **{
            "sensor.drift": np.any(a(sf.drift) != 0),
            "sensor.stuck": np.any(np.asarray(sf.stuck, bool)),
            "sensor.gripper_bias": np.any(a(sf.gripper_bias) != 0),
        },
    )
    bad = [k for k, v in unsupported.items() if v]
    if bad:
        raise ValueError(f"scenarios.{bad[0]}: not modelled by the MuJoCo recorder (blocked joints and encoder biases only)")
    return Runs(
        start=a(sc.theta_start),
        goal=a(sc.theta_goal),
        move_start=a(sc.move_start),
        duration=a(sc.move_duration),
        blocked=fault > 0,
        onset=a(sc.onset),
        encoder_noise=a(sc.encoder_noise),
        gripper_noise=a(sc.gripper_noise),
        seed=np.asarray(sc.seed, np.int64),
        bias=a(sf.bias),
        bias_onset=a(sf.onset),
    )


def record(
    rigid: RigidArm, scenarios, n_steps: int, *, controller: PIGains | None = None, dt: float = DT, source: str = "mujoco", chunk: int = CHUNK
) -> list[Recording]:
    """Closed-loop MuJoCo recordings of the runs of ``scenarios`` (the module docstring).

    Args:
      rigid: the arm MuJoCo simulates (``true_arm()`` in the study).
      scenarios: a ``jaxfdi.Scenario`` batch of B runs (``runs_of``: what is read, what refused).
      n_steps: samples per recording (N).
      controller: the PI gains and saturation (default ``jaxfdi.default_params().controller``).
      dt: sample time in s; source: the recordings' sources are ``"{source}[b]"``.
      chunk: runs stepped together.
    Returns:
      B ``Recording``s of ``t (N,)`` s, ``u, tau, y (N, 3)`` (V, N m, rad), ``x_g (N, 2)`` m and
      ``fault (N, 3)``.
    """
    runs = runs_of(scenarios)
    gains = jaxfdi.default_params().controller if controller is None else controller
    template = build(rigid, dt)
    out = []
    for lo in range(0, len(runs.seed), chunk):
        part = take_runs(runs, slice(lo, lo + chunk))
        out += record_chunk(template, part, n_steps, gains, dt, [f"{source}[{b}]" for b in range(lo, lo + len(part.seed))])
    return out


def take_runs(runs: Runs, index: slice) -> Runs:
    """The runs ``index`` of ``runs``."""
    return Runs(**{f.name: getattr(runs, f.name)[index] for f in dataclasses.fields(Runs)})


def record_chunk(template: mujoco.MjModel, runs: Runs, n_steps: int, gains: PIGains, dt: float, sources: list) -> list[Recording]:
    """``record`` for one chunk of runs, each on its own copy of ``template`` (its brakes'
    ``eq_data`` are its own)."""
    b_count, n_joints = runs.start.shape
    models = [copy.deepcopy(template) for _ in range(b_count)]
    datas = [mujoco.MjData(m) for m in models]
    for d, q0 in zip(datas, runs.start):
        d.qpos[:] = q0
    enc_noise, grip_noise = np.zeros((b_count, n_steps, n_joints)), np.zeros((b_count, n_steps, 2))
    for b, seed in enumerate(runs.seed):
        rng = np.random.default_rng(int(seed))  # each run's own stream: the same recording in any batch
        enc_noise[b] = runs.encoder_noise[b] * rng.standard_normal((n_steps, n_joints))
        grip_noise[b] = runs.gripper_noise[b] * rng.standard_normal((n_steps, 2))
    y, u, tau, x_g = (np.zeros((b_count, n_steps, k)) for k in (n_joints, n_joints, n_joints, 2))
    fault = np.zeros((b_count, n_steps, n_joints))
    z = np.zeros((b_count, n_joints))
    locked = np.zeros((b_count, n_joints), bool)
    sensors = np.zeros((b_count, template.nsensordata))
    steps = int(round(dt / template.opt.timestep))
    for n in range(n_steps):
        t = n * dt
        q = np.stack([d.qpos for d in datas])
        y[:, n] = q + enc_noise[:, n] + np.where(t >= runs.bias_onset, runs.bias, 0.0)
        v = quintic_setpoints(runs.start, runs.goal, runs.move_start, runs.duration, t)
        u[:, n], z = pi_step(gains, v - y[:, n], z, dt)
        active = runs.blocked & (t >= runs.onset[:, None])  # the fault schedule of jaxfdi.sim.loop: t_n >= onset
        fault[:, n] = active
        for b, j in zip(*np.nonzero(active & ~locked)):  # the brake engages at this sample's angle
            models[b].eq_data[j, 0] = q[b, j]
            datas[b].eq_active[j] = 1
        locked |= active
        for b, (m, d) in enumerate(zip(models, datas)):
            d.ctrl[:] = u[b, n]
            mujoco.mj_step(m, d)  # RK4 evaluates the sensors at the start of a step: the sample instant
            sensors[b] = d.sensordata
            if steps > 1:
                mujoco.mj_step(m, d, steps - 1)
        tau[:, n] = sensors[:, :n_joints]
        x_g[:, n] = sensors[:, n_joints : n_joints + 2] + grip_noise[:, n]
    t = np.arange(n_steps) * dt
    return [
        Recording(t=t, y=y[b], u=u[b], tau=tau[b], x_g=x_g[b], fault=fault[b], mask=np.ones(n_steps, bool), start=np.asarray(0.0), source=sources[b])
        for b in range(b_count)
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="folder for the CSV recordings")
    ap.add_argument("--n", type=int, default=8, help="fault-free recordings (default 8)")
    ap.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    ap.add_argument("--steps", type=int, default=2500, help="samples per recording (default 2500, 2.5 s)")
    args = ap.parse_args(argv)
    sc = jaxfdi.sample_scenarios(args.n, seed=args.seed, plant="rigid", mismatch=0.0, min_move=0.3, faults=[[0, 0, 0]])
    out = Path(args.out)
    for b, rec in enumerate(record(true_arm(), sc, args.steps)):
        jaxfdi.io.save_csv(out / f"mujoco{b:04d}.csv", recording_columns(rec))
    print(f"{args.n} recordings of {args.steps} samples in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
