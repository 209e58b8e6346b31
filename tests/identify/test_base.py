"""``jaxfdi.identify.base``: the regressor reproduces the inverse dynamics, the rank and the base
parameters of the planar chain are the closed-form ones (Khalil and Dombre's rules: ``m_1``
absent, each mass absorbed by the links before it, the first armature beside ``Izz1``), a
horizontal table loses the first link's moment, voltages add the back-EMF damping and the
scale."""

import jax.numpy as jnp
import numpy as np

from jaxfdi.dynamics import rigid_arm
from jaxfdi.identify.base import arm_of_standard, base_parameters, inverse_dynamics, regressor, standard_names, standard_parameters

ARM = rigid_arm(masses=(3.3, 1.8, 1.1), com=(0.45, 0.42, 0.27), inertia=(0.27, 0.1, 0.033), viscous=(0.25, 0.08, 0.06))


def samples(n=200, seed=0):
    rng = np.random.default_rng(seed)
    return tuple(jnp.asarray(rng.normal(size=(n, 3)) * s) for s in (1.0, 2.0, 5.0))


def test_the_regressor_times_the_standard_parameters_is_the_inverse_dynamics():
    q, v, a = samples()
    y = np.asarray(regressor(ARM, q, v, a))
    pi = standard_parameters(ARM)
    np.testing.assert_allclose(y @ pi, np.asarray(inverse_dynamics(ARM, q, v, a)).reshape(-1), rtol=1e-10, atol=1e-10)
    back = arm_of_standard(jnp.asarray(pi), ARM)
    for f in ("masses", "com", "inertia", "armature", "viscous", "coulomb"):
        np.testing.assert_allclose(getattr(back, f), getattr(ARM, f), rtol=1e-12)
    assert standard_names(3)[:4] == ["mc1", "mc2", "mc3", "Izz1"] and len(pi) == 18


def test_the_base_parameters_of_the_planar_chain_are_the_closed_form_ones():
    q, v, a = samples()
    base = base_parameters(regressor(ARM, q, v, a), standard_names(3), standard_parameters(ARM))
    assert base.rank == 14 and base.values.shape == (14,)
    assert base.unidentifiable == (
        "armature1: only in Izz1 + 1 armature1",
        "m1: no effect",
        "m2: only in mc1 + 1 m2, Izz1 + 1 m2",
        "m3: only in mc1 + 1 m3, mc2 + 0.8 m3, Izz1 + 1 m3, Izz2 + 0.64 m3",
    )
    m, c, inertia, arm = (np.asarray(getattr(ARM, k)) for k in ("masses", "com", "inertia", "armature"))
    l1, l2 = 1.0, 0.8
    izz = inertia + m * c**2
    closed = {  # the standard results for a planar chain with relative angles
        "mc1 + 1 m2 + 1 m3": m[0] * c[0] + l1 * (m[1] + m[2]),
        "mc2 + 0.8 m3": m[1] * c[1] + l2 * m[2],
        "Izz1 + 1 armature1 + 1 m2 + 1 m3": izz[0] + arm[0] + l1**2 * (m[1] + m[2]),
        "Izz2 + 0.64 m3": izz[1] + l2**2 * m[2],
        "Izz3": izz[2],
    }
    got = dict(zip(base.base, base.values))
    for name, value in closed.items():
        assert abs(got[name] - value) < 1e-9, (name, got[name], value)


def test_a_horizontal_table_and_voltages():
    q, v, a = samples(seed=1)
    flat = rigid_arm(gravity=0.0)
    base = base_parameters(regressor(flat, q, v, a), standard_names(3))
    # without gravity the first link's moment acts nowhere: mc1 (with what it absorbs) is lost
    assert base.rank == 13 and any(u.startswith("mc1: no effect") for u in base.unidentifiable)
    y = np.asarray(regressor(ARM, q, v, a))
    extra = np.zeros((y.shape[0], 3))
    extra[np.arange(y.shape[0]), np.tile(np.arange(3), y.shape[0] // 3)] = np.asarray(v).reshape(-1)
    volts = base_parameters(np.concatenate([y, extra], axis=1), standard_names(3) + ["k_omega1", "k_omega2", "k_omega3"], voltages=True)
    assert volts.rank == 14 and "k_omega2: only in viscous2 + 1 k_omega2" in volts.unidentifiable and volts.unidentifiable[-1].startswith("scale:")
