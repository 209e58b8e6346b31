"""``RigidArm``: the physical parameters of the coupled planar arm, their defaults and checks.

Geometry and frames: joint ``i`` rotates about z; ``theta_i`` is relative to link ``i-1``
(``phi_i = theta_1 + ... + theta_i`` is link ``i``'s absolute angle); link ``i`` lies along its
local x axis, its centre of mass ``com_i`` from its joint. Gravity acts along -y (the arm moves
in a vertical plane); ``gravity = 0`` is an arm on a horizontal table.

Joint friction is ``viscous * omega + coulomb * tanh(omega / coulomb_width)``: the tanh smooths
the Coulomb step over about ``coulomb_width`` rad/s (default 0.01 rad/s) so the dynamics stay
differentiable and the RK4 integrator sees no discontinuity. A smaller width is a sharper
step and a stiffer ODE: its slope ``coulomb / coulomb_width`` over the joint inertia should stay
well below ``2.8 / h`` (RK4's stability limit at sub-step ``h``).

Motor per joint (DC motor, electrical time constant neglected, current ``i = (u - ke r omega) / R``
at rotor speed ``r omega``): joint torque ``tau_m = r kt (u - ke r omega) / R`` for the voltage
``u`` (V), gear ratio ``r``, torque constant ``kt`` (N m/A), back-EMF constant ``ke`` (V s/rad),
winding resistance ``R`` (ohm). The rotor inertia ``J_m`` reflected through the gear,
``armature = r^2 J_m``, adds to the mass-matrix diagonal.

Defaults and how they were chosen
---------------------------------
Links: the default link lengths of ``jaxfdi.Arm`` (1.0, 0.8, 0.6) m, as uniform rods of
(3, 2, 1) kg (aluminium tubes), centre of mass at mid-link and inertia ``m l^2 / 12`` about it.
Gear ratio 100 on every joint, rotor inertias (20, 10, 5) 10^-6 kg m^2, i.e. armature
(0.2, 0.1, 0.05) kg m^2; viscous (0.2, 0.1, 0.05) N m s/rad, Coulomb (0.3, 0.2, 0.1) N m.

Motor constants: linearised about ``omega = 0`` with the coupling and Coulomb friction left
out, joint ``i`` is ``J_eff omega' = -b omega + k_u u`` with ``J_eff = M_ii(theta_nom)``
(armature included), ``b = viscous + r^2 kt ke / R``, ``k_u = r kt / R``: a first-order servo
``omega' = (-omega + K u) / tau`` with ``tau = J_eff / b`` and ``K = k_u / b``. Matching the
servo defaults of ``core/plant.py`` (``tau = (0.05, 0.04, 0.03)`` s, ``K = (1.0, 1.2, 1.5)``
rad/s/V) at the nominal configuration ``NOMINAL_THETA = (pi/4, pi/4, pi/4)`` (the middle of the
default joint limits ``[0, pi/2]``) gives ``J_eff = (7.9888, 1.6261, 0.17)`` kg m^2 and

- ``b = J_eff / tau``, ``r kt / R = K b``, so ``r^2 kt ke / R = r ke K b = b - viscous``, i.e.
  ``ke = (b - viscous) / (r K b)``;
- with the SI motor identity ``kt = ke`` (power balance of the motor): ``kt = ke`` as above and
  ``R = r kt / (K b) = (b - viscous) / (K^2 b^2)``.

That is ``kt = ke = (0.009987, 0.008313, 0.006608)`` (N m/A = V s/rad) and
``R = (0.006251, 0.01704, 0.07774)`` ohm: ``servo_equivalent`` gives the servo defaults back to
better than 0.05 %. The servo defaults imply strong drives (160, 49, 8.5 N m per volt at the
joints; about 0.4 V holds each joint against gravity when stretched out), which a real arm gets
from a current amplifier; the model is the same.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from numpy.typing import ArrayLike

from jaxfdi._validation import as_float_array, check_positive_int, check_range, is_concrete, numeric_array

# equals jaxfdi.Arm's default lengths (core/arm.py DEFAULT_LENGTHS; this layer cannot import core,
# tests/test_dynamics.py asserts they stay equal)
DEFAULT_LENGTHS = (1.0, 0.8, 0.6)  # m
DEFAULT_SUBSTEPS = 2  # RK4 sub-steps per sample (dynamics/integrate.py docstring)
DEFAULT_MASSES = (3.0, 2.0, 1.0)  # kg
DEFAULT_COM = (0.5, 0.4, 0.3)  # m, mid-link
DEFAULT_INERTIA = (0.25, 0.32 / 3, 0.03)  # kg m^2 about the COM, uniform rods m l^2 / 12
DEFAULT_ARMATURE = (0.2, 0.1, 0.05)  # kg m^2, r^2 J_m with r = 100, J_m = (20, 10, 5) 1e-6 kg m^2
DEFAULT_GRAVITY = 9.81  # m/s^2 along -y
DEFAULT_VISCOUS = (0.2, 0.1, 0.05)  # N m s/rad
DEFAULT_COULOMB = (0.3, 0.2, 0.1)  # N m
DEFAULT_COULOMB_WIDTH = (0.01, 0.01, 0.01)  # rad/s
DEFAULT_GEAR = (100.0, 100.0, 100.0)
DEFAULT_TORQUE_CONSTANT = (0.009987, 0.008313, 0.006608)  # N m/A, solved in the module docstring
DEFAULT_RESISTANCE = (0.006251, 0.01704, 0.07774)  # ohm
DEFAULT_BACK_EMF = DEFAULT_TORQUE_CONSTANT  # V s/rad, = kt in SI units

NOMINAL_THETA = (np.pi / 4, np.pi / 4, np.pi / 4)  # rad, where the defaults match the servo

# field -> (lower bound, lower bound open, unit); every per-joint field has shape (J,)
PER_JOINT = {
    "lengths": (0.0, True, "m"),
    "masses": (0.0, True, "kg"),
    "com": (0.0, False, "m"),  # up to the link length, checked per joint
    "inertia": (0.0, True, "kg m^2"),
    "armature": (0.0, False, "kg m^2"),
    "viscous": (0.0, False, "N m s/rad"),
    "coulomb": (0.0, False, "N m"),
    "coulomb_width": (0.0, True, "rad/s"),
    "gear": (0.0, True, ""),
    "torque_constant": (0.0, True, "N m/A"),
    "resistance": (0.0, True, "ohm"),
    "back_emf": (0.0, False, "V s/rad"),
}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RigidArm:
    """Physical parameters of a planar serial arm with J revolute joints and DC motors.

    Every field is an array leaf, so a jitted function of a ``RigidArm`` compiles once for
    every set of numbers of the same shapes (and ``jax.grad`` gives a ``RigidArm`` of
    derivatives). Build one with ``rigid_arm(**overrides)``, which checks it; the bare
    constructor does not check (gradients and traced values pass through it), ``check_rigid``
    checks one built otherwise.

    Attributes (all (J,) but ``gravity`` ()):
      lengths:         link lengths in m, > 0.
      masses:          link masses in kg, > 0.
      com:             distance of each link's centre of mass from its joint along the link, in
                       m, in ``[0, lengths]``.
      inertia:         each link's inertia about its centre of mass (z axis), kg m^2, > 0.
      armature:        rotor inertia reflected through the gear ``r^2 J_m``, kg m^2, >= 0
                       (added to the mass-matrix diagonal).
      gravity:         m/s^2 along -y, >= 0 (0: horizontal table).
      viscous:         viscous joint friction, N m s/rad, >= 0.
      coulomb:         Coulomb joint friction, N m, >= 0.
      coulomb_width:   rad/s, > 0: Coulomb friction is ``coulomb * tanh(omega / coulomb_width)``.
      gear:            gear ratio r (motor turns per joint turn), > 0.
      torque_constant: motor kt, N m/A, > 0.
      resistance:      winding resistance R, ohm, > 0.
      back_emf:        motor ke, V s/rad, >= 0.
      substeps:        static int >= 1, RK4 sub-steps per sample when the arm is a plant or
                       model of the simulator (a new value compiles once).
    """

    lengths: jax.Array
    masses: jax.Array
    com: jax.Array
    inertia: jax.Array
    armature: jax.Array
    gravity: jax.Array
    viscous: jax.Array
    coulomb: jax.Array
    coulomb_width: jax.Array
    gear: jax.Array
    torque_constant: jax.Array
    resistance: jax.Array
    back_emf: jax.Array
    substeps: int = dataclasses.field(default=DEFAULT_SUBSTEPS, metadata=dict(static=True))

    @property
    def n_joints(self) -> int:
        """The joint count ``J``: the last axis of ``lengths`` (J,)."""
        return int(np.shape(self.lengths)[-1])

    @classmethod
    def default(cls) -> RigidArm:
        """The default arm (module docstring), checked: same as ``rigid_arm()``."""
        return rigid_arm()


FIELDS = tuple(f.name for f in dataclasses.fields(RigidArm) if f.name != "substeps")  # the array leaves

DEFAULTS = {
    "lengths": DEFAULT_LENGTHS,
    "masses": DEFAULT_MASSES,
    "com": DEFAULT_COM,
    "inertia": DEFAULT_INERTIA,
    "armature": DEFAULT_ARMATURE,
    "gravity": DEFAULT_GRAVITY,
    "viscous": DEFAULT_VISCOUS,
    "coulomb": DEFAULT_COULOMB,
    "coulomb_width": DEFAULT_COULOMB_WIDTH,
    "gear": DEFAULT_GEAR,
    "torque_constant": DEFAULT_TORQUE_CONSTANT,
    "resistance": DEFAULT_RESISTANCE,
    "back_emf": DEFAULT_BACK_EMF,
}


def rigid_arm(**overrides: ArrayLike) -> RigidArm:
    """The default ``RigidArm`` with ``overrides`` (field name -> value), checked.

    A per-joint field given as a scalar applies to every joint (``rigid_arm(coulomb=0.0)``).
    An arm with another joint count needs every per-joint field of that length.

    Raises:
      ValueError: an unknown field, or any check of ``check_rigid``.
    """
    unknown = sorted(set(overrides) - set(FIELDS) - {"substeps"})
    if unknown:
        raise ValueError(f"rigid_arm: unknown field(s) {unknown}; the fields are {list(FIELDS) + ['substeps']}")
    values = {**DEFAULTS, **overrides}
    n = np.shape(numeric_array("rigid.lengths", values["lengths"]))
    n = n[0] if len(n) == 1 else None
    if n is not None:
        for name in PER_JOINT:
            if np.ndim(values[name]) == 0:  # a scalar for every joint
                values[name] = np.full((n,), float(numeric_array(f"rigid.{name}", values[name])))
    return check_rigid(RigidArm(**values))


def check_rigid(rigid: RigidArm, batch: tuple = ()) -> RigidArm:
    """Checks shapes and values of ``rigid``; returns it with float64 numpy leaves.

    Shapes are checked always (they are static); values only where concrete (inside ``jit`` a
    traced arm passes through unchecked). ``batch``: leading axes every leaf carries (one arm
    per scenario of a batch).

    Raises:
      ValueError: naming the field (and joint index) and its allowed range: non-positive
        length, mass, inertia, gear, torque constant, resistance or Coulomb width; negative
        armature, friction or back-EMF constant or gravity; a centre of mass outside
        ``[0, length]``; a non-finite value; a wrong shape.
    """
    if not isinstance(rigid, RigidArm):
        raise ValueError(f"expected a RigidArm, got {type(rigid).__name__}")
    batch = tuple(batch)
    shape = np.shape(rigid.lengths)
    if len(shape) != len(batch) + 1 or shape[: len(batch)] != batch or shape[-1] == 0:
        lead = f"{batch} + " if batch else ""
        raise ValueError(f"rigid.lengths must have shape {lead}(J,), one length per link, got shape {shape}")
    n = shape[-1]
    for name in FIELDS:
        want = batch + (() if name == "gravity" else (n,))
        got = np.shape(getattr(rigid, name))
        if got != want:
            raise ValueError(f"rigid.{name} must have shape {want} (J = {n} joints from rigid.lengths), got {got}")
    check_positive_int("rigid.substeps (RK4 sub-steps per sample)", rigid.substeps)
    if not is_concrete(*(getattr(rigid, name) for name in FIELDS)):
        return rigid
    values = {name: as_float_array(f"rigid.{name}", getattr(rigid, name)) for name in FIELDS}
    for name, (lo, lo_open, unit) in PER_JOINT.items():
        if name == "com":
            continue  # its range depends on the joint: below
        check_range(f"rigid.{name}", values[name], lo, None, lo_open=lo_open, unit=unit)
    com, length = values["com"], values["lengths"]
    outside = (com < 0) | (com > length)  # the centre of mass lies on its own link
    if np.any(outside):
        i = np.unravel_index(int(np.argmax(outside)), com.shape)
        where = f" (at index {tuple(int(k) for k in i[:-1])})" if batch else ""
        raise ValueError(f"rigid.com (joint {int(i[-1]) + 1}) = {com[i]:g} is outside its allowed range [0, {length[i]:g}] m (0 to the link length){where}")
    check_range("rigid.gravity", values["gravity"], 0.0, None, unit="m/s^2")
    return RigidArm(**values, substeps=int(rigid.substeps))


def with_payload(rigid: RigidArm, payload: ArrayLike) -> RigidArm:
    """``rigid`` carrying a point mass ``payload`` (kg, >= 0; (...) for a batch of arms) at the
    tip: the last link's mass, centre of mass and inertia about it (parallel-axis theorem)."""
    payload = np.asarray(payload, np.float64)
    check_range("payload", payload, 0.0, None, unit="kg")
    m, c, inertia, length = (np.asarray(getattr(rigid, k), np.float64)[..., -1] for k in ("masses", "com", "inertia", "lengths"))
    total = m + payload
    com = (m * c + payload * length) / total
    new_inertia = inertia + m * (c - com) ** 2 + payload * (length - com) ** 2

    def last(name, value):
        arr = np.array(np.broadcast_to(getattr(rigid, name), np.broadcast_shapes(np.shape(getattr(rigid, name)), np.shape(value) + (1,))), np.float64)
        arr[..., -1] = value
        return arr

    return dataclasses.replace(rigid, masses=last("masses", total), com=last("com", com), inertia=last("inertia", new_inertia))
