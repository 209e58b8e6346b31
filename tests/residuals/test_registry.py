"""Adding a residual generator is writing one class and registering it: a toy generator written
here (not shipped) runs through ``simulate``, a tuning step, a params-file round trip and a sweep
like the built-in ones, and the registry refuses what does not follow the protocol."""

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi.residuals import ResidualGenerator, generator_names, register, unregister


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Toy(ResidualGenerator):
    """Command/motion mismatch of an integrating joint ``theta' = K u``: the windowed estimate
    ``e_n = forget e_{n-1} + (1 - forget) (u_{n-1} - (y_n - y_{n-1}) / (K dt))`` in V, about 0
    while the joint follows its command at steady speed and ``u`` when it is blocked."""

    gain: jax.Array  # (J,) rad/s/V
    forget: jax.Array  # ()

    name: ClassVar[str] = "toy"
    threshold: ClassVar[tuple] = (2.0, 2.0, 2.0)
    trainable: ClassVar[dict] = dict(forget="logit", gain="log")
    scalars: ClassVar[tuple] = ("forget",)

    @classmethod
    def default(cls, n_joints, encoder_noise=2e-4):
        return cls(gain=np.full(n_joints, 1.0), forget=np.float64(0.98))

    def check(self, model, n_joints, dt, all_encoders):
        super().check(model, n_joints, dt, all_encoders)
        self.needs_every_encoder(all_encoders)

    def init(self, model, consts, theta0):
        zero = jnp.zeros_like(theta0)
        return theta0, zero, zero  # last reading, last command, estimate

    def update(self, fdi, consts, state, y, u, dt, layout=None):
        y1, u1, e = state
        e = self.forget * e + (1 - self.forget) * (u1 - (y - y1) / (self.gain * dt))
        return (y, u, e), e

    def angle(self, state):
        return state[0]


def numpy_toy(y, u, theta0, gain, forget, dt):
    """The toy residual replayed in numpy from the recorded readings and commands (N, J)."""
    y1, u1, e = np.asarray(theta0, float), np.zeros(y.shape[1]), np.zeros(y.shape[1])
    out = np.empty_like(y)
    for n in range(y.shape[0]):
        e = forget * e + (1 - forget) * (u1 - (y[n] - y1) / (gain * dt))
        out[n], y1, u1 = e, y[n], u[n]
    return out


@pytest.fixture
def toy():
    register(Toy)
    yield Toy
    unregister("toy")


def test_a_registered_generator_runs_like_a_built_in_one(toy, tmp_path):
    assert "toy" in generator_names()
    params = jaxfdi.default_params(generator="toy")
    assert isinstance(params.generator, Toy) and tuple(params.detector.threshold) == Toy.threshold
    sc = jaxfdi.make_scenarios([0.3, 0.9, 0.5], [1.1, 0.4, 1.2], move_duration=0.9, fault=[0.0, 1.0, 0.0], onset=0.5, encoder_noise=0.0)
    m, traj = jaxfdi.simulate(sc, params=params, n_steps=1200, record=True, dtype=jnp.float64)
    # the simulator feeds the detector exactly the protocol's residual
    want = numpy_toy(np.asarray(traj.measured), np.asarray(traj.u), np.asarray(sc.theta_start), 1.0, 0.98, 1e-3)
    np.testing.assert_allclose(np.asarray(traj.x_c1), want, rtol=1e-9, atol=1e-9)
    assert bool(m.detected) and 1 in np.flatnonzero(np.asarray(m.alarm))
    assert np.isnan(float(m.k_hat[1]))  # not an input-offset estimate: eq. 9 does not apply
    # a params file round trip
    back = jaxfdi.io.load_params(jaxfdi.io.save_params(tmp_path / "toy.json", params))
    assert isinstance(back.generator, Toy) and jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(params)
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(back)):
        np.testing.assert_array_equal(a, b)
    # its checks run before tracing
    with pytest.raises(ValueError, match="params.generator.gain must be shape \\(3,\\)"):
        jaxfdi.default_params(generator=Toy(gain=np.ones(2), forget=np.float64(0.9)))
    with pytest.raises(ValueError, match="needs every encoder"):
        jaxfdi.default_params(generator="toy", outputs=["theta1", "gripper"])


def test_a_registered_generator_tunes_and_sweeps(toy, tmp_path):
    from jaxfdi import sweep as sw

    result = jaxfdi.tuning.tune(
        jaxfdi.default_params(generator="toy"), iterations=2, batch_size=16, n_steps=400, calibration_runs=0, recalibrate_every=0, dtype=jnp.float32
    )
    assert [r["iteration"] for r in result.history] == [0, 1] and all(np.isfinite(r["objective"]) for r in result.history)
    assert set(jaxfdi.tuning.current_values(result.params)) == {"forget", "gain"}
    text = """
[sweep]
name = "toy"
seed = 3
samples = 4
steps = 500
chunk_size = 8
generator = "toy"

[scenario]
fault = [[0, 1, 0], [1, 0, 0]]
duration = 0.3
move_start = 0.05
onset = 0.2
"""
    (tmp_path / "toy.toml").write_text(text)
    spec = sw.load_sweep(tmp_path / "toy.toml")
    scen, params, _ = sw.chunk_scenarios(spec, 0)
    assert isinstance(params.generator, Toy)
    sw.run_sweep(spec, tmp_path / "out")
    sw.merge(spec, tmp_path / "out")
    with np.load(tmp_path / "out" / "results.npz") as z:
        detected = z["detected"][:8]
    np.testing.assert_array_equal(detected, np.asarray(jaxfdi.simulate(scen, params=params, n_steps=spec.steps).detected))


def test_the_registry_refuses_what_breaks_the_protocol():
    with pytest.raises(ValueError, match="must subclass jaxfdi.residuals.ResidualGenerator"):
        register(dict)
    with pytest.raises(ValueError, match="generator name 'kalman' is taken"):
        register(type("Other", (Toy,), {"name": "kalman"}))
    with pytest.raises(ValueError, match="built-in generator 'observer' cannot be removed"):
        unregister("observer")
    with pytest.raises(ValueError, match="unknown residual generator 'toy'"):
        jaxfdi.default_params(generator="toy")  # not registered outside the fixture
    with pytest.raises(ValueError, match="params.generator must be a registered residual generator"):
        jaxfdi.default_params(generator=Toy(gain=np.ones(3), forget=np.float64(0.9)))


def test_every_built_in_generator_says_what_the_tools_need():
    from jaxfdi.residuals import BUILTIN
    from jaxfdi.tuning import TRANSFORMS, trainable_of

    for cls in BUILTIN:
        assert len(cls.threshold) == 3 and len(cls.effort_gain) == 3 and cls.description, cls
        assert set(trainable_of(cls.name).values()) <= set(TRANSFORMS), cls
        if not cls.offset_estimate:  # the adaptive threshold a |u| is for residuals in volts
            assert cls.effort_gain == (0.0, 0.0, 0.0), cls
