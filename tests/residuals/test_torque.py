"""The coupled arm's torque residual (``jaxfdi.residuals.torque``) and the brake that makes it
structured: float64 checks against plain-numpy references, the engagement's momentum balance,
the residual's structure on a blocked joint, and the tuning objective's gradient against
central differences."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import tuning
from jaxfdi.dynamics import bias, mass_matrix, rigid_arm, rigid_step
from jaxfdi.residuals import TorqueSettings, torque_bound, tracking_filter


def test_tracking_filter_is_the_alpha_beta_recursion():
    rng = np.random.default_rng(0)
    y = np.cumsum(rng.normal(0, 1e-3, (50, 3)), 0)
    alpha = np.array([0.2, 0.5, 0.9])
    beta = alpha**2 / (2 - alpha)
    th, om = np.zeros(3), np.zeros(3)
    jt, jo = jnp.zeros(3), jnp.zeros(3)
    for yn in y:
        pred = th + 1e-3 * om
        th, om = pred + alpha * (yn - pred), om + beta / 1e-3 * (yn - pred)
        jt, jo = tracking_filter(jnp.asarray(alpha), jt, jo, jnp.asarray(yn), 1e-3)
    np.testing.assert_allclose(np.asarray(jt), th, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jo), om, rtol=1e-10)


def test_torque_bound_is_the_margins_times_the_model_torques():
    # each torque term bounded on its own (triangle inequality): independent mismatches do not
    # cancel, e.g. a link's centrifugal torque against its motor's back-EMF damping
    arm = rigid_arm()
    s = TorqueSettings.default(3)
    th, om, acc = np.array([0.3, 0.8, 0.4]), np.array([0.5, -0.7, 1.1]), np.array([2.0, -1.0, 0.5])
    gravity = np.asarray(bias(arm, th, np.zeros(3)))
    k_w = np.asarray(arm.gear) ** 2 * np.asarray(arm.torque_constant) * np.asarray(arm.back_emf) / np.asarray(arm.resistance)
    velocity = np.abs(np.asarray(bias(arm, th, om)) - gravity) + np.abs((np.asarray(arm.viscous) + k_w) * om)
    inertial = np.abs(np.asarray(mass_matrix(arm, th)) * acc[None, :]).sum(1)
    coulomb = np.asarray(arm.coulomb) * np.abs(np.tanh(om / np.asarray(arm.coulomb_width)))
    want = 0.08 * (inertial + velocity + np.abs(gravity)) + 0.3 * coulomb
    np.testing.assert_allclose(np.asarray(torque_bound(s, arm, jnp.asarray(th), jnp.asarray(om), jnp.asarray(acc))), want, rtol=1e-12)


def test_brakes_keep_the_free_joints_momenta():
    # the brake's impulse acts on its own joint: p_f = M_ff om_f + M_fl om_l is kept across the
    # engagement (numpy reference on the mass matrix); the locked joint stops, bitwise
    arm = rigid_arm(gravity=0.0, coulomb=0.0, viscous=0.0, back_emf=0.0)
    th, om = jnp.array([0.3, 0.9, 0.5]), jnp.array([0.6, -0.4, 0.8])
    for locked in ([False, True, False], [True, False, True]):
        lk = np.asarray(locked)
        th1, om1 = rigid_step(arm, th, om, jnp.zeros(3), 1e-9, substeps=1, locked=jnp.asarray(lk))
        m = np.asarray(mass_matrix(arm, np.asarray(th)))
        free = ~lk
        want = np.zeros(3)
        want[free] = np.linalg.solve(m[np.ix_(free, free)], (m @ np.asarray(om))[free])
        np.testing.assert_allclose(np.asarray(om1), want, rtol=1e-7, atol=1e-9)  # 1 ns of free motion after the impulse
        assert np.max(np.abs(np.asarray(om1) - np.where(lk, 0.0, np.asarray(om)))) > 1e-2  # the free joints did change
        assert np.all(np.asarray(om1)[lk] == 0.0) and np.all(np.asarray(th1)[lk] == np.asarray(th)[lk])
    # no lock: nothing changes (the engagement is the identity)
    a = rigid_step(arm, th, om, jnp.ones(3), 1e-3, locked=jnp.zeros(3, bool))
    b = rigid_step(arm, th, om, jnp.ones(3), 1e-3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def rigid_scenarios(noise=0.0):
    return jaxfdi.make_scenarios(
        [[0.3, 0.9, 0.5]] * 2, [[1.1, 0.4, 1.2]] * 2, move_duration=1.0, fault=[[0, 0, 0], [0, 1, 0]], onset=0.5, plant=rigid_arm(), encoder_noise=noise
    )


def test_torque_residual_shows_the_brake_on_its_own_joint_only():
    # the nominal model is the plant (no mismatch, no noise): the healthy run's residual is the
    # encoder difference's error as a velocity only (mV), the blocked joint's is its brake
    # torque (V), and the other joints stay under 1 % of it: the structured residual an
    # isolation needs
    params = jaxfdi.default_params(generator="torque")
    m, traj = jaxfdi.simulate(rigid_scenarios(), params=params, n_steps=900, record=True, dtype=jnp.float64)
    r = np.asarray(traj.x_c1)
    assert np.max(np.abs(r[0])) < 0.01
    after = r[1, 510:]
    assert np.max(np.abs(after[:, 1])) > 5.0  # V: the brake
    assert np.max(np.abs(after[:, [0, 2]])) < 0.01 * np.max(np.abs(after[:, 1]))
    assert bool(m.isolation_correct[1]) and not bool(m.false_alarm[0])
    np.testing.assert_allclose(float(m.k_hat[1, 1]), 1.0, atol=0.3)


def test_torque_generator_needs_the_rigid_model():
    with pytest.raises(ValueError, match="needs the rigid model"):
        jaxfdi.default_params(generator="torque", model="servo")
    with pytest.raises(ValueError, match="alpha"):
        jaxfdi.default_params(generator=dataclasses.replace(TorqueSettings.default(3), alpha=np.full(3, 1.5)))


def test_gradient_of_the_coupled_arm_objective_matches_central_differences():
    base = jaxfdi.sim.cast_floats(jaxfdi.default_params(generator="torque"), jnp.float64)
    kw = dict(plant="rigid", com_mismatch=0.05, duration_range=(0.25, 0.35), onset_range=(0.2, 0.5))
    faulty = jaxfdi.sample_scenarios(4, seed=5, faults=jaxfdi.all_fault_matrices(3)[1:], **kw)
    free = tuning.fault_free_runs(3, seed=6, **kw)
    prep = lambda sc: jaxfdi.sim.prepare_batch(jaxfdi.Arm(), base, sc, 350, jnp.float64)[1]  # noqa: E731
    sett = jaxfdi.sim.cast_floats(tuning.make_settings(base, temperature=0.05 * tuning.residual_scale(base)), jnp.float64)
    # the study's objective: thresholds at each joint's largest fault-free peak (the "max" rule)
    # one program: its value part gives the differences (a second, forward-only program would
    # double the compile, the largest part of this test)
    fn = jax.jit(jax.value_and_grad(lambda lp: tuning.objective(lp, base, prep(faulty), prep(free), sett, 350, int(base.detector.hold), 50, "max")[0]))
    lp = tuning.to_log(base)
    assert len(lp) == 8 and sum(np.size(v) for v in lp.values()) == 24
    value, grad = fn(lp)
    checked = 0
    for k in ("k_o", "smoothing", "gravity_margin", "acc_margin", "effort_gain"):
        for j in range(3):
            eps = 1e-5
            d = np.zeros(3)
            d[j] = eps
            fd = (float(fn({**lp, k: lp[k] + d})[0]) - float(fn({**lp, k: lp[k] - d})[0])) / (2 * eps)
            g = float(np.asarray(grad[k])[j])
            assert g == pytest.approx(fd, rel=1e-4, abs=1e-6 * max(1.0, abs(float(value)))), (k, j, g, fd)
            checked += abs(fd) > 1e-3
    assert checked >= 4  # the objective does depend on these numbers
