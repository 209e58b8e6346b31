"""``jaxfdi.sim.mismatch``: the coupled arms ``sample_scenarios`` draws around the nominal one
(masses within the mismatch, lengths kept), validated and batch invariant in the simulator."""

import jax
import jax.numpy as jnp
import numpy as np

import jaxfdi
from jaxfdi.dynamics import rigid_arm, with_payload


def test_sampled_rigid_batch_is_mismatched_validated_and_batch_invariant():
    sc = jaxfdi.sample_scenarios(8, seed=3, plant="rigid", payload=0.5)
    base = with_payload(rigid_arm(), 0.5)
    rel = np.asarray(sc.plant.masses) / np.asarray(base.masses)
    assert np.all(np.abs(rel - 1) <= 0.05) and np.ptp(rel) > 0.01
    np.testing.assert_array_equal(np.asarray(sc.plant.lengths), np.broadcast_to(base.lengths, (8, 3)))
    whole = jaxfdi.simulate(sc, n_steps=400, dtype=jnp.float64)
    half = jaxfdi.simulate(jax.tree_util.tree_map(lambda x: np.asarray(x)[4:], sc), n_steps=400, dtype=jnp.float64)
    # two batch sizes are two programs: the same numbers to float64 rounding (measured: 1 ulp)
    np.testing.assert_allclose(np.asarray(whole.final_theta)[4:], np.asarray(half.final_theta), rtol=1000 * np.finfo(np.float64).eps, atol=0)
