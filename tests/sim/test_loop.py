"""``jaxfdi.sim.loop``: the static switches of ``Features`` (noise, timing, sensor faults, partial
faults) change the program, not the numbers: a neutral setting gives the simpler program's run."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import jaxfdi
from jaxfdi.sim.loop import Features
from jaxfdi.sim.segments import run_supervised
from jaxfdi.sim.supervisor import Supervisor

# the reference comparisons use explicit parameters, not the defaults (which may be re-tuned)
PARAMS = jaxfdi.default_params(kp=30.0, ki=150.0, u_max=12.0, k_r=20.0, k_i=200.0, threshold=0.6, hold=5, effort_gain=0.1, effort_pole=0.98)


def test_program_without_noise_equals_the_noisy_program_at_zero_noise():
    # simulate compiles a program that draws no noise when the batch has none; it must give
    # the numbers of the general program fed zero noise, and so must the program with every
    # feature on (extended fault model, sensor faults, the sticking estimate) fed neutral
    # settings. They are other programs, which XLA may fuse and contract differently (the
    # fusion emitters do: 1 ulp in a signature peak): equal to float64 rounding.
    sc = jaxfdi.sample_scenarios(16, seed=4, encoder_noise=0.0, gripper_noise=0.0)
    fast, traj = jaxfdi.simulate(sc, params=PARAMS, n_steps=1500, record=True, dtype=jnp.float64, supervisor=True)
    devices = tuple(jax.local_devices())
    args = (jaxfdi.Arm(), PARAMS, dataclasses.replace(sc, seed=np.asarray(sc.seed, np.uint32)), Supervisor())
    assert np.any(np.isfinite(np.asarray(fast.alarm_time)))  # alarms fired: the comparison sees them
    # (the supervisor's probe of locked joints is on by default: in both programs)
    for features, rtol in ((Features(noise=True, probe=True), 1e-13), (Features(noise=True, timing=True, sensors=True, partial=True, probe=True), 1e-13)):
        ref, signals = run_supervised(*jaxfdi.sim.cast_floats(args, jnp.float64), 1500, True, devices, features, ())
        ref = jaxfdi.with_optimal_error(ref, sc)
        for name in ("alarm_time", "final_theta", "k_hat", "signature_peak", "noise_peak", "theta0_hat", "joint_motion", "final_tip_error", "diagnosis"):
            np.testing.assert_allclose(np.asarray(getattr(fast, name)), np.asarray(getattr(ref, name)), rtol=rtol, atol=100 * rtol, err_msg=name)
        for name in ("measured", "x_c1", "gripper"):
            np.testing.assert_allclose(np.asarray(getattr(traj, name)), np.asarray(signals[name]), rtol=rtol, atol=100 * rtol, err_msg=name)
