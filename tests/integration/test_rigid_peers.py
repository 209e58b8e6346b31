"""The rigid-plant peers of benchmarks/bench_rigid.py (benchmarks/rigid_peers.py: a vectorised
numpy batch and a per-scenario loop on pinocchio's ``aba``) simulate the same model as
jaxfdi.simulate: in float64 they reproduce its recorded joint angles, alarm steps and estimated
blocking positions, with observer option (a) (servo model) and (b) (rigid model), on a batch
whose faults start, and brake joints, within the horizon."""

import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from rigid_peers import peer_inputs, simulate_numpy, simulate_pinocchio  # noqa: E402

N_STEPS = 250
MODELS = ("servo", "rigid")


@pytest.fixture(scope="module")
def batch():
    # the 8 binary fault matrices; short moves with the onset inside the horizon (70-190 ms)
    scen = jaxfdi.sample_scenarios(
        8, seed=1, plant="rigid", encoder_noise=0.0, gripper_noise=0.0, move_start=0.02, duration_range=(0.3, 0.5), onset_range=(0.1, 0.4)
    )
    assert np.all(scen.onset < 0.2) and np.array_equal(scen.fault.sum(0), [4, 4, 4])
    ref = {}
    for model in MODELS:
        params = jaxfdi.default_params(model=model)
        metrics, traj = jaxfdi.simulate(scen, params=params, n_steps=N_STEPS, record=True, dtype=jnp.float64)
        alarm_step = np.where(np.isfinite(metrics.alarm_time), np.round(np.asarray(metrics.alarm_time) / params.dt), N_STEPS).astype(int)
        ref[model] = dict(inputs=peer_inputs(scen, params), theta=np.asarray(traj.theta), alarm_step=alarm_step, theta0_hat=np.asarray(metrics.theta0_hat))
    return scen, ref


def check_same(out, ref):
    assert out["theta"].shape == ref["theta"].shape
    np.testing.assert_allclose(out["theta"], ref["theta"], rtol=0, atol=1e-9)
    assert np.array_equal(out["alarm_step"], ref["alarm_step"])
    assert np.array_equal(np.isnan(out["theta0_hat"]), np.isnan(ref["theta0_hat"]))
    np.testing.assert_allclose(np.nan_to_num(out["theta0_hat"]), np.nan_to_num(ref["theta0_hat"]), rtol=0, atol=1e-9)


@pytest.mark.parametrize("model", MODELS)
def test_numpy_batch_matches_jaxfdi(batch, model):
    scen, ref = batch
    r = ref[model]
    check_same(simulate_numpy(r["inputs"], N_STEPS, np.float64, record=True), r)
    # the batch exercises the brakes: the blocked joints hold their angle from onset on
    onset = np.ceil(scen.onset / 1e-3).astype(int)
    for b, j in zip(*np.nonzero(scen.fault)):
        assert np.all(r["theta"][b, onset[b] + 1 :, j] == r["theta"][b, onset[b], j])
    assert (r["alarm_step"] < N_STEPS).sum() >= 12


def test_numpy_batch_float32(batch):
    _, ref = batch
    r = ref["servo"]
    out = simulate_numpy(r["inputs"], N_STEPS, np.float32, record=True)
    assert out["theta"].dtype == np.float32
    np.testing.assert_allclose(out["theta"], r["theta"], rtol=0, atol=1e-4)


@pytest.mark.parametrize("model", MODELS)
def test_pinocchio_loop_matches_jaxfdi(batch, model):
    pytest.importorskip("pinocchio")
    _, ref = batch
    r = ref[model]
    check_same(simulate_pinocchio(r["inputs"], N_STEPS, record=True), r)
