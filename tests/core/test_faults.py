"""``jaxfdi.core.faults``: fault matrices, labels and the blocked command (eq. 10-12), the lock's
checks, and the fuller fault model of section 5 (per-joint starts, clearing, incipient ramps,
the two readings of a partial fault, sensor faults) in the simulator against a plain-numpy
reference."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference_numpy import scenario_inputs, simulate_numpy

import jaxfdi

ARM = jaxfdi.Arm()


def test_fault_matrices_and_blocked_command():
    k = jaxfdi.all_fault_matrices()
    assert k.shape == (8, 3) and len({tuple(r) for r in k}) == 8
    np.testing.assert_array_equal(jaxfdi.fault_code(k), np.arange(8))
    assert [jaxfdi.fault_label(r) for r in k[[0, 1, 6, 7]]] == ["none", "J1", "J2+J3", "J1+J2+J3"]
    theta = np.array([0.3, 0.6, 0.9])
    lock = jaxfdi.Lock(np.array([True, False, True]), np.array([0.1, 0.0, 1.2]))
    np.testing.assert_allclose(jaxfdi.blocked_command(theta, lock), [0.1, 0.6, 1.2])
    kd = np.asarray(jaxfdi.fault_matrix(np.array([1.0, 0.0, 1.0])))
    np.testing.assert_allclose((np.eye(3) - kd) @ theta + kd @ lock.theta0, [0.1, 0.6, 1.2])
    partial = jaxfdi.Lock(np.array([0.25, 0.0, 1.0]), np.array([0.1, 0.0, 1.2]))
    np.testing.assert_allclose(jaxfdi.blocked_command(theta, partial), [0.75 * 0.3 + 0.25 * 0.1, 0.6, 1.2])


def test_bad_lock():
    with pytest.raises(ValueError, match="lock.mask"):
        jaxfdi.Lock(np.array([0.0, 1.5, 0.0]), np.zeros(3))
    with pytest.raises(ValueError, match="blocking position"):
        jaxfdi.validate_lock(ARM, jaxfdi.Lock.from_joints({2: 2.0}))
    with pytest.raises(ValueError, match="lock joint"):
        jaxfdi.Lock.from_joints({4: 0.0})


PARAMS = jaxfdi.default_params(kp=30.0, ki=150.0, u_max=12.0, k_r=20.0, k_i=200.0, threshold=0.6, hold=5, effort_gain=0.1, effort_pole=0.98)


def reference(sc, params, n_steps):
    s = scenario_inputs(sc, extended=True)
    p = params
    args = (p.dt, p.controller.kp, p.controller.ki, p.controller.u_max, p.observer.k_r, p.observer.k_i, p.observer.model.a, p.observer.model.b)
    return simulate_numpy(
        s, ARM.lengths, *args, p.detector.threshold, int(p.detector.hold), n_steps, effort_gain=p.detector.effort_gain, effort_pole=p.detector.effort_pole
    )


def fault_kinds_batch():
    """One scenario per new fault kind, noise-free; the same move for all."""
    start, goal = [0.3, 0.4, 0.5], [1.2, 1.1, 1.3]
    inf = np.inf
    rows = [
        dict(fault=[1, 0, 1], stagger=[0, 0, 0.3]),  # staggered blocks
        dict(fault=[0, 1, 0], clear=[inf, 0.9, inf]),  # a jam that clears
        dict(fault=[0.6, 0, 0], ramp=[0.4, 0, 0]),  # incipient, sticking
        dict(fault=[0, 0.5, 0], partial="mix"),  # eq. 10 mix
        dict(encoder_bias=[0.03, 0, 0], encoder_onset=[0.7, inf, inf]),
        dict(encoder_stuck=[False, True, False], encoder_onset=[inf, 0.6, inf]),
        dict(encoder_drift=[0, 0, 0.2], encoder_onset=[inf, inf, 0.5]),
    ]
    one = lambda sc: jax.tree_util.tree_map(lambda x: np.asarray(x)[None], sc)  # noqa: E731 (a batch of one)
    return [one(jaxfdi.make_scenarios(start, goal, move_start=0.1, move_duration=1.5, onset=0.5, **r)) for r in rows]


@pytest.fixture(scope="module")
def kinds():
    scs = fault_kinds_batch()
    out = []
    for sc in scs:
        m, tr = jaxfdi.simulate(sc, params=PARAMS, n_steps=1500, record=True, dtype=jnp.float64)
        out.append((sc, m, tr, reference(jaxfdi.sim.cast_floats(sc, jnp.float64), PARAMS, 1500)))
    return out


def test_each_fault_kind_equals_the_numpy_reference(kinds):
    for i, (_, m, tr, ref) in enumerate(kinds):
        for name in ("theta", "measured", "x_c1"):
            np.testing.assert_allclose(np.asarray(getattr(tr, name)), ref[name], rtol=0, atol=1e-9, err_msg=f"row {i} {name}")
        alarm = np.where(np.isfinite(m.alarm_time), np.round(np.asarray(m.alarm_time) / 1e-3), 1500)
        np.testing.assert_array_equal(alarm, ref["alarm_step"], err_msg=f"row {i}")
        np.testing.assert_allclose(np.asarray(m.final_theta), ref["final_theta"], atol=1e-9)
        np.testing.assert_allclose(np.asarray(m.k_hat), ref["k_hat"], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(np.asarray(m.excited), ref["excited"], err_msg=f"row {i}")
    # the cases did what they say: a staggered joint blocks later, a cleared jam moves again,
    # a stuck encoder holds its reading while the joint moves
    theta = [np.asarray(k[2].theta)[0] for k in kinds]
    assert np.ptp(theta[0][500:800, 2]) > 0.05 and np.ptp(theta[0][800:, 2]) == 0.0 and np.ptp(theta[0][500:, 0]) == 0.0
    assert np.ptp(theta[1][500:900, 1]) == 0.0 and np.ptp(theta[1][900:, 1]) > 0.05
    measured = np.asarray(kinds[5][2].measured)[0]
    assert np.ptp(measured[600:, 1]) == 0.0 and np.ptp(theta[5][600:, 1]) > 0.1
