"""The plant behind the simulator's step, and the FDI model's own step: decoupled joint servos
(``JointModel``, exact ZOH) or the coupled rigid-body arm (``RigidArm``, RK4 sub-steps).

The kind is the type of ``Scenario.plant`` (and of ``SimParams.observer.model`` for the model):
a pytree's type is part of its structure, so each kind compiles its own program and numbers
never recompile. The paper's observer uses the decoupled nominal servos as its model
(option (a): coupling and gravity act as model mismatch) or the nominal rigid arm (option (b):
eq. 3 with the nominal nonlinear model, driven by ``u + x_c1``).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxfdi.core.plant import JointModel, model_step, plant_step, split
from jaxfdi.dynamics import RigidArm, rigid_step
from jaxfdi.fusion import DIRECT, Layout

PLANTS = ("servo", "rigid")

# a plant or FDI model: the decoupled servos or the coupled arm
PlantModel = JointModel | RigidArm


def plant_kind(model: PlantModel) -> str:
    """``"servo"`` for a ``JointModel``, ``"rigid"`` for a ``RigidArm``."""
    if isinstance(model, JointModel):
        return "servo"
    if isinstance(model, RigidArm):
        return "rigid"
    raise ValueError(f"a plant or model must be a JointModel (decoupled servos) or a RigidArm (coupled arm), got {type(model).__name__}")


def state_order(model: PlantModel) -> int:
    """Number of state components per joint (``x[0]`` the angle; 2 for the rigid arm)."""
    return model.order if isinstance(model, JointModel) else 2


def is_servo(model: PlantModel, order: int | None = None) -> bool:
    """Whether ``model`` is the decoupled servos (of state order ``order``, when given)."""
    return isinstance(model, JointModel) and (order is None or model.order == order)


def step_consts(model: PlantModel):
    """What the step needs of a plant or model, computed once per rollout outside the scan:
    the split ZOH coefficients of a ``JointModel``, the ``RigidArm`` itself."""
    return split(model) if isinstance(model, JointModel) else model


def advance_plant(model: PlantModel, consts, x: tuple, u, k, dt, layout: Layout = DIRECT) -> tuple:
    """The real joints over one sample with the fault ``k (J,)`` active (eq. 10-12).

    Servos: ``plant_step``. Rigid arm: a fully blocked joint (``k = 1``) is braked inside the
    integration (its velocity goes to zero at once and it holds its angle; the other joints
    move with the locked joint's inertia and feel its reaction); a partial fault then moves
    the joint only a fraction ``1 - k`` of its free step, as ``plant_step`` does.

    Args:
      x: ``(theta, omega, ...)`` components, each (J,); u: (J,) V; k: (J,) in [0, 1]; dt: s;
      layout: the program's static ``jaxfdi.fusion.Layout`` (the rigid arm's integration).
    """
    if isinstance(model, JointModel):
        return plant_step(consts, x, u, k)
    theta, omega = rigid_step(model, x[0], x[1], u, dt, locked=k >= 1, layout=layout)
    return ((1 - k) * theta + k * x[0], (1 - k) * omega)


def advance_model(model: PlantModel, consts, xm: tuple, v, *, dt, layout: Layout = DIRECT) -> tuple:
    """The healthy nominal model over one sample driven by ``v (J,)`` V (``u + x_c1`` in the
    observer), laid out by ``layout``."""
    if isinstance(model, JointModel):
        return model_step(consts, xm, v)
    return tuple(rigid_step(model, xm[0], xm[1], v, dt, layout=layout))


def initial_state(model: PlantModel, theta) -> tuple:
    """At rest at ``theta (J,)``: ``(theta, 0, ...)``."""
    zeros = jnp.zeros_like(theta)
    return (theta,) + (zeros,) * (state_order(model) - 1)
