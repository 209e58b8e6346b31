"""``jaxfdi.core.sensors``: the counter-based encoder noise is standard normal and independent
across joints, samples and seeds."""

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from jaxfdi.core.sensors import normals, stream_key


def test_counter_noise_is_standard_normal_and_independent():
    keys = stream_key(jnp.arange(400, dtype=jnp.uint32))
    steps = jnp.arange(500)
    z = np.asarray(jax.vmap(lambda k: jax.vmap(lambda n: normals(k, n, 0, 3, jnp.float64))(steps))(keys))  # (400, 500, 3)
    flat = z.reshape(-1)
    assert abs(flat.mean()) < 0.01 and abs(flat.std() - 1) < 0.01
    assert abs(scipy.stats.kurtosis(flat, fisher=False) - 3) < 0.05
    assert scipy.stats.kstest(flat, "norm").pvalue > 1e-3
    assert abs(np.corrcoef(z[..., 0].ravel(), z[..., 1].ravel())[0, 1]) < 0.01
    assert abs(np.corrcoef(z[:, :-1, 0].ravel(), z[:, 1:, 0].ravel())[0, 1]) < 0.01  # consecutive samples
    assert abs(np.corrcoef(z[:-1, :, 0].ravel(), z[1:, :, 0].ravel())[0, 1]) < 0.01  # neighbouring seeds
    assert np.abs(flat).max() < 6.0
