"""``jaxfdi.tuning.params``: the tuned numbers of every built-in generator in unconstrained form
and back (float64), the transforms written out, and the checks of the tuned set."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import tuning
from jaxfdi.residuals import generator_names

MODELS = dict(torque="rigid")  # the generators that need the coupled arm's model


@pytest.mark.parametrize("name", sorted(generator_names()))
def test_to_log_and_back_is_the_identity_inside_the_ranges(name):
    base = jaxfdi.default_params(generator=name, model=MODELS.get(name, "servo"), effort_gain=0.1)
    values = tuning.current_values(base)
    assert set(values) == set(tuning.trainable_of(name)) == set(tuning.trainable_for(base))
    back = tuning.current_values(tuning.from_log(base, tuning.to_log(base)))
    for k, v in values.items():
        np.testing.assert_allclose(back[k], v, rtol=1e-12, err_msg=k)


def test_the_transforms_written_out():
    base = jaxfdi.default_params(k_r=(20.0, 30.0, 40.0), effort_gain=(0.0, 0.2, 0.9999))
    lp = tuning.to_log(base)
    np.testing.assert_allclose(lp["k_r"], np.log([20.0, 30.0, 40.0]), rtol=1e-15)  # log
    a = np.clip([0.0, 0.2, 0.9999], tuning.EFFORT_FLOOR, 1 - tuning.EFFORT_FLOOR)  # logit, floored: a gain at 0 can move
    np.testing.assert_allclose(lp["effort_gain"], np.log(a / (1 - a)), rtol=1e-12)
    momentum = jaxfdi.default_params(generator="momentum")
    k_o, dt = np.asarray(momentum.generator.k_o), float(momentum.dt)
    np.testing.assert_allclose(tuning.to_log(momentum)["k_o"], np.log(k_o * dt / (1 - k_o * dt)), rtol=1e-12)  # logit of k_o dt
    nat = tuning.natural(momentum, {"k_o": jnp.asarray([0.0, 10.0, -10.0])})
    np.testing.assert_allclose(nat["k_o"], np.array([0.5, 1 / (1 + np.exp(-10)), 1 / (1 + np.exp(10))]) / dt, rtol=1e-12)  # inside (0, 1 / dt)
    assert set(tuning.all_trainable()) >= set(tuning.TRAINABLE) | {"k_o", "forget"}
    assert tuning.residual_scale(base) == 1.0


def test_the_tuned_set_and_the_setters():
    base = jaxfdi.default_params()
    assert tuning.check_trainable(base, None) == tuning.trainable_for(base) == tuning.TRAINABLE
    assert tuning.check_trainable(base, ["k_r"]) == ("k_r",)
    with pytest.raises(ValueError, match=r"trainable must be a non-empty subset of \('k_r', 'k_i', 'effort_gain'\) for the 'observer' generator"):
        tuning.check_trainable(base, ["k_r", "forget"])
    p = tuning.with_gains(base, 25.0, (200.0, 250.0, 300.0), 0.4, effort_gain=0.05)
    np.testing.assert_array_equal(p.observer.k_r, [25.0] * 3)
    np.testing.assert_array_equal(p.observer.k_i, [200.0, 250.0, 300.0])
    np.testing.assert_array_equal(p.detector.threshold, [0.4] * 3)
    np.testing.assert_array_equal(p.detector.effort_gain, [0.05] * 3)
    q = tuning.with_tuned(base, {"k_r": 33.0}, (0.2, 0.3, 0.4))
    np.testing.assert_array_equal(q.observer.k_r, [33.0] * 3)
    np.testing.assert_array_equal(q.detector.threshold, [0.2, 0.3, 0.4])
    np.testing.assert_array_equal(tuning.with_threshold(base, np.ones(3)).detector.threshold, np.ones(3))
    with pytest.raises(ValueError, match="outside its allowed range"):
        tuning.with_tuned(base, {"k_r": -1.0}, 0.3)
