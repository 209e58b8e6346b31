"""``jaxfdi.residuals.base.ResidualGenerator``: what the protocol gives a subclass by default
(shape checks naming the field, the model and output checks, the step constants, not
element-wise) and what a subclass must write."""

import dataclasses
from typing import ClassVar

import jax
import numpy as np
import pytest

import jaxfdi
from jaxfdi.dynamics import rigid_arm
from jaxfdi.residuals import ResidualGenerator


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Minimal(ResidualGenerator):
    """Only the numbers and a name: every method left to the base class."""

    gain: jax.Array  # (J,)
    forget: jax.Array  # ()

    name: ClassVar[str] = "minimal"
    scalars: ClassVar[tuple] = ("forget",)


def test_the_default_check_wants_one_value_per_joint_and_scalars_as_scalars():
    servo = jaxfdi.default_params().observer.model
    Minimal(np.ones(3), np.float64(0.5)).check(servo, 3, 1e-3, True)  # passes
    with pytest.raises(ValueError, match=r"params.generator.gain must be shape \(3,\) \(one per joint\), got shape \(2,\)"):
        Minimal(np.ones(2), np.float64(0.5)).check(servo, 3, 1e-3, True)
    with pytest.raises(ValueError, match=r"params.generator.forget must be a scalar, got shape \(3,\)"):
        Minimal(np.ones(3), np.ones(3)).check(servo, 3, 1e-3, True)


def test_the_model_and_output_checks_name_the_generator():
    g = Minimal(np.ones(3), np.float64(0.5))
    g.needs_every_encoder(True)
    with pytest.raises(ValueError, match="generator 'minimal' needs every encoder among the outputs"):
        g.needs_every_encoder(False)
    g.needs_servo2(jaxfdi.default_params().observer.model)
    with pytest.raises(ValueError, match="generator 'minimal' needs the nominal servo model of order 2"):
        g.needs_servo2(rigid_arm())
    third = jaxfdi.lti_joints(np.stack([np.diag([-1.0, -2.0, -3.0])] * 3), np.ones((3, 3)), np.array([1.0, 0.0, 0.0]), 1e-3)
    with pytest.raises(ValueError, match="order 2"):
        g.needs_servo2(third)


def test_the_defaults_and_what_a_subclass_must_write():
    g = Minimal(np.ones(3), np.float64(0.5))
    consts = object()
    assert g.consts(None, consts, 1e-3) is consts  # the model's step constants, as they are
    assert g.elementwise(jaxfdi.default_params().observer.model) is False
    assert (g.description, g.offset_estimate, g.observer_loop, g.has_margin, g.default_model) == ("", False, False, False, "servo")
    assert g.effort_gain == (0.0, 0.0, 0.0) and g.trainable == {}
    for call in (
        lambda: Minimal.default(3),
        lambda: g.init(None, None, np.zeros(3)),
        lambda: g.update(None, None, None, None, None, 1e-3),
        lambda: g.angle(None),
        lambda: g.margin(None, None, None),
    ):
        with pytest.raises(NotImplementedError):
            call()
