"""The parameters and the short batches shared by the tuning tests: explicit parameters (the defaults
may be re-tuned) and short moves whose faults all fall inside the horizon."""

import jax.numpy as jnp
import numpy as np

import jaxfdi
from jaxfdi import tuning
from jaxfdi.sim.run import cast_floats

# explicit parameters (the defaults may be re-tuned): the first-guess observer, slower than the
# plant's PI loop on joint 1, a fixed threshold
PARAMS = jaxfdi.default_params(k_r=20.0, k_i=200.0, threshold=0.6, effort_gain=0.0)
N_STEPS = 500
HOLD = int(PARAMS.detector.hold)
# a point where every term is active: low thresholds (healthy peaks near h), joint 1 and 2
# loops slower than the plant's PI loop (speed penalty on), an adaptive threshold on
POINT = tuning.with_gains(PARAMS, (20.0, 30.0, 25.0), (200.0, 300.0, 250.0), (0.15, 0.2, 0.25), (0.05, 0.1, 0.08))


def short_batch(n=12, seed=3, faults=None):
    """Short moves, onsets early enough that every fault falls inside ``N_STEPS``."""
    sc = jaxfdi.sample_scenarios(n, seed=seed, faults=faults, duration_range=(0.25, 0.35), onset_range=(0.2, 0.5))
    return cast_floats(sc, jnp.float64)


BATCH = short_batch()  # all 8 fault matrices, fault-free included
FAULTY = short_batch(14, seed=5, faults=jaxfdi.all_fault_matrices(3)[1:])
FREE = short_batch(8, seed=6, faults=np.zeros((1, 3)))
