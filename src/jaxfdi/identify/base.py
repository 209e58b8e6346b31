"""The coupled arm's inverse dynamics as a linear regression, and which parameter combinations
the recordings identify (the base parameters).

With the link lengths and gravity known, ``tau = M(q) a + h(q, v) + friction(v)`` is linear in
the *standard* parameters of each link ``i``: its mass ``m_i``, first moment ``mc_i = m_i c_i``
(kg m), inertia about its joint ``Izz_i = I_i + m_i c_i^2`` (kg m^2), the armature and the
viscous and Coulomb friction (the Coulomb width fixed): ``tau = Y(q, v, a) pi``
(``jaxfdi.dynamics.chain``: every term of ``M`` and ``h`` is a sum of ``Izz_a + l_a^2 sum_{i>a}
m_i``, ``mc_a + l_a sum_{i>a} m_i`` and ``l_a`` times the latter). Not every column of ``Y`` is
independent: ``m_1`` does not appear at all, each ``m_i`` only through the links before it, the
first joint's armature only beside ``Izz_1``. The *base parameters* are the independent
combinations. ``base_parameters`` finds them on the regressor of the recorded motion by a
greedy rank-revealing pass over the columns in a fixed priority order (first moments and
inertias before the masses, the armature after the inertias): a column that adds less than
``rcond`` of its own norm to the span of the kept ones is dependent, and the least-squares
coefficients on the kept ones say into which combinations it is absorbed. Motor voltages as
the recorded signal add the back-EMF damping ``k_omega`` (one column per joint, the same as the
viscous friction's) and make the whole set identifiable only up to one common factor.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi.dynamics import RigidArm, bias, friction, mass_matrix

STANDARD = ("mc", "Izz", "armature", "viscous", "coulomb", "m")  # the priority order of the columns
RCOND = 1e-6  # a column adding less than this of its norm to the kept span is dependent


def standard_parameters(arm: RigidArm) -> np.ndarray:
    """``pi (6 J,)``: the standard parameters of ``arm`` in the order of ``STANDARD`` (all of
    joint 1..J for each kind), kg m, kg m^2, kg m^2, N m s/rad, N m, kg."""
    return np.concatenate([np.asarray(x, np.float64) for x in standard_parts(arm)])


def standard_names(n_joints: int) -> list[str]:
    """The names of ``standard_parameters``: ``mc1 .. mcJ, Izz1 .. , m1 .. mJ``."""
    return [f"{k}{j + 1}" for k in STANDARD for j in range(n_joints)]


def arm_of_standard(pi, template: RigidArm) -> RigidArm:
    """The ``RigidArm`` of standard parameters ``pi (6 J,)`` (the other fields ``template``'s);
    differentiable, unchecked."""
    n = template.n_joints
    part = {k: pi[i * n : (i + 1) * n] for i, k in enumerate(STANDARD)}
    com = part["mc"] / part["m"]
    return dataclasses.replace(
        template, masses=part["m"], com=com, inertia=part["Izz"] - part["mc"] * com, armature=part["armature"], viscous=part["viscous"], coulomb=part["coulomb"]
    )


def inverse_dynamics(arm: RigidArm, q, v, a):
    """Joint torques ``M(q) a + h(q, v) + friction(v)`` (..., J) N m of angles, velocities and
    accelerations ``(..., J)`` (rad, rad/s, rad/s^2)."""
    return jnp.einsum("...jk,...k->...j", mass_matrix(arm, q), a) + bias(arm, q, v) + friction(arm, v)


@jax.jit
def regressor(template: RigidArm, q, v, a):
    """``Y (n J, 6 J)``: the derivative of the torques of samples ``q, v, a (n, J)`` in the
    standard parameters (exact: the torques are linear in them), rows sample-major."""
    pi = jnp.concatenate([jnp.asarray(x, q.dtype) for x in standard_parts(template)])
    return jax.jacfwd(lambda p: inverse_dynamics(arm_of_standard(p, template), q, v, a).reshape(-1))(pi)


def standard_parts(arm: RigidArm) -> tuple:
    """The standard parameters of ``arm`` as jax expressions, one (J,) array per kind (traced
    arms too)."""
    m, c = jnp.asarray(arm.masses), jnp.asarray(arm.com)
    kinds = dict(mc=m * c, Izz=jnp.asarray(arm.inertia) + m * c * c, armature=arm.armature, viscous=arm.viscous, coulomb=arm.coulomb, m=m)
    return tuple(jnp.asarray(kinds[k]) for k in STANDARD)


@dataclasses.dataclass(frozen=True)
class BaseParameters:
    """What the regressor of the recorded motion identifies.

    Attributes:
      names: the regressor's columns (standard parameters, then ``k_omega1..J`` for voltages).
      rank: the number of independent combinations (base parameters).
      base: one string per base parameter, the kept column and what it absorbs, e.g.
        ``"Izz1 + 1 armature1 + 0.64 m2 + 1 m3"``.
      unidentifiable: one string per dependent column: ``"m1: no effect"`` or
        ``"m2: only in mc1 + 1 m2, Izz1 + 1 m2"``; and, for voltages, the common factor.
      values: (rank,) the base parameters of the arm given to ``base_parameters`` (None
        without one).
      kept: (rank,) the indices of the kept columns; absorbed: (rank, P - rank) the weights of
        the dependent columns in each base parameter.
    """

    names: tuple
    rank: int
    base: tuple
    unidentifiable: tuple
    values: np.ndarray | None = None
    kept: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    absorbed: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))

    def of(self, values) -> np.ndarray:
        """The base parameters (rank,) of any parameter vector ``values (P,)`` (in ``names``)."""
        values = np.asarray(values, np.float64)
        dependent = np.setdiff1d(np.arange(len(self.names)), self.kept)
        return values[self.kept] + self.absorbed @ values[dependent]

    def as_dict(self) -> dict:
        out = dict(rank=self.rank, columns=len(self.names), base=list(self.base), unidentifiable=list(self.unidentifiable))
        return out | ({} if self.values is None else dict(values=np.asarray(self.values).tolist()))


def independent_columns(y: np.ndarray, rcond: float = RCOND) -> list[int]:
    """The columns of ``y (n, P)`` kept by the greedy pass in column order (modified
    Gram-Schmidt, twice): those adding at least ``rcond`` of their norm to the kept span."""
    basis, kept = [], []
    top = np.linalg.norm(y, axis=0).max()
    for k in range(y.shape[1]):
        col = y[:, k].copy()
        norm = np.linalg.norm(col)
        for _ in range(2):
            for q in basis:
                col -= (q @ col) * q
        if norm > rcond * top and np.linalg.norm(col) > rcond * norm:
            basis.append(col / np.linalg.norm(col))
            kept.append(k)
    return kept


def term(coef: float, name: str) -> str:
    return f"{'-' if coef < 0 else '+'} {abs(coef):.3g} {name}"


def base_parameters(y: np.ndarray, names, values=None, voltages: bool = False, rcond: float = RCOND) -> BaseParameters:
    """``BaseParameters`` of the regressor ``y (n, P)`` with columns ``names`` (``regressor``,
    with any motor columns appended); ``values (P,)``: a parameter vector whose base parameters
    to return (e.g. the fitted arm's); ``voltages``: the recorded signal is the motor voltage
    (the common factor is named)."""
    y = np.asarray(y, np.float64)
    names = tuple(names)
    kept = independent_columns(y, rcond)
    dependent = [k for k in range(y.shape[1]) if k not in kept]
    coef = np.linalg.lstsq(y[:, kept], y[:, dependent], rcond=None)[0] if dependent else np.zeros((len(kept), 0))
    # a term adding less than rcond of its dependent column is rounding, not a combination, and
    # so is every term of a column that is itself rounding (a float32 regressor's)
    norms = np.linalg.norm(y, axis=0)
    dep_norms = norms[dependent]
    coef[np.abs(coef) * norms[kept][:, None] < rcond * dep_norms[None]] = 0.0
    coef[:, dep_norms <= rcond * norms.max()] = 0.0
    base = [names[k] + "".join(f" {term(coef[i, d], names[dependent[d]])}" for d in range(len(dependent)) if coef[i, d]) for i, k in enumerate(kept)]
    unident = []
    for d, k in enumerate(dependent):
        into = [names[kept[i]] + f" {term(coef[i, d], names[k])}" for i in range(len(kept)) if coef[i, d]]
        unident.append(f"{names[k]}: " + (f"only in {', '.join(into)}" if into else "no effect"))
    if voltages:
        unident.append("scale: the voltages fix every parameter only up to one common factor (masses, inertias, friction and motor torque constants together)")
    out = BaseParameters(names=names, rank=len(kept), base=tuple(base), unidentifiable=tuple(unident), kept=np.asarray(kept, np.int64), absorbed=coef)
    return out if values is None else dataclasses.replace(out, values=out.of(values))
