"""``jaxfdi.fastmath``: the element-wise maths XLA vectorises on CPU (the small-angle cosine and
sine, the float32 polynomials, the sorting network) against numpy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfdi import fastmath


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_small_angle_cosine_and_sine_are_exact_to_the_dtype(dtype):
    from jaxfdi.dynamics.chain import cos_sin_small

    d = np.linspace(-0.2, 0.2, 20001).astype(dtype)
    c, s = cos_sin_small(jnp.asarray(d))
    eps = np.finfo(dtype).eps  # the float32 polynomials are shorter (degree 6 and 7)
    np.testing.assert_allclose(np.asarray(c, np.float64), np.cos(d.astype(np.float64)), rtol=0, atol=eps)
    np.testing.assert_allclose(np.asarray(s, np.float64), np.sin(d.astype(np.float64)), rtol=0, atol=eps)


EPS32 = float(np.finfo(np.float32).eps)


def test_float32_polynomials_are_within_a_few_ulps_of_numpy_in_float64():
    rng = np.random.default_rng(0)
    t = rng.uniform(-2 * np.pi, 2 * np.pi, 20000).astype(np.float32)
    s, c = fastmath.sincos(jnp.asarray(t))
    assert s.dtype == jnp.float32 and c.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(s, np.float64), np.sin(t.astype(np.float64)), rtol=0, atol=2 * EPS32)  # measured: 0.7 eps
    np.testing.assert_allclose(np.asarray(c, np.float64), np.cos(t.astype(np.float64)), rtol=0, atol=2 * EPS32)
    y, x = (rng.normal(size=20000).astype(np.float32) for _ in range(2))
    a = np.asarray(fastmath.atan2(jnp.asarray(y), jnp.asarray(x)), np.float64)
    np.testing.assert_allclose(a, np.arctan2(y.astype(np.float64), x.astype(np.float64)), rtol=0, atol=4 * EPS32)  # measured: 2.2 eps
    u = np.concatenate([[-1.0, 0.0, 1.0], rng.uniform(-1, 1, 20000)]).astype(np.float32)
    np.testing.assert_allclose(
        np.asarray(fastmath.acos(jnp.asarray(u)), np.float64), np.arccos(u.astype(np.float64)), rtol=0, atol=4 * EPS32
    )  # measured: 2.4 eps


def test_atan2_keeps_the_signed_zeros_of_jnp():
    y = np.array([0.0, -0.0, 0.0, -0.0, 1.0], np.float32)
    x = np.array([-1.0, -1.0, 1.0, 1.0, 0.0], np.float32)
    got = np.asarray(fastmath.atan2(jnp.asarray(y), jnp.asarray(x)))
    want = np.arctan2(y, x)  # pi, -pi, 0, -0, pi/2
    np.testing.assert_allclose(got, want, rtol=0, atol=EPS32)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(want))


def test_other_dtypes_call_the_jnp_functions():
    t = jnp.asarray(np.random.default_rng(1).uniform(-10, 10, 200))
    s, c = fastmath.sincos(t)
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(t)))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(t)))
    np.testing.assert_array_equal(np.asarray(fastmath.atan2(t, t[::-1])), np.asarray(jnp.arctan2(t, t[::-1])))
    u = t / 10
    np.testing.assert_array_equal(np.asarray(fastmath.acos(u)), np.asarray(jnp.arccos(u)))


def test_sqrt0_is_zero_with_a_zero_derivative_at_and_below_zero():
    np.testing.assert_array_equal(np.asarray(fastmath.sqrt0(jnp.asarray([-1.0, 0.0, 4.0, 2.25]))), [0.0, 0.0, 2.0, 1.5])
    grad = jax.grad(fastmath.sqrt0)
    assert float(grad(0.0)) == 0.0 and float(grad(-1.0)) == 0.0 and float(grad(4.0)) == pytest.approx(0.25, rel=1e-15)


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_the_sorting_network_has_batchers_comparator_count(k):
    # Batcher's odd-even merge sort of n = 2^k inputs: (k^2 - k + 4) 2^(k - 2) - 1 comparators
    n = 2**k
    assert len(fastmath.sorting_network(n)) == (k * k - k + 4) * 2 ** (k - 2) - 1
    assert all(0 <= i < j < n for i, j in fastmath.sorting_network(n))


@pytest.mark.parametrize("n", [2, 3, 5, 7, 12, 14])
def test_the_sorting_network_sorts_every_zero_one_input_and_random_values(n):
    # the 0-1 principle: a comparator network that sorts every 0/1 input sorts every input
    bits = (np.arange(2**n)[:, None] >> np.arange(n)[None]) & 1  # (2^n, n)
    v = [bits[:, i] for i in range(n)]
    for i, j in fastmath.sorting_network(n):
        v[i], v[j] = np.minimum(v[i], v[j]), np.maximum(v[i], v[j])
    np.testing.assert_array_equal(np.stack(v, 1), np.sort(bits, 1))
    x = np.random.default_rng(n).normal(size=(n, 50))
    got = fastmath.sort_values([jnp.asarray(r) for r in x])
    np.testing.assert_array_equal(np.stack([np.asarray(g) for g in got]), np.sort(x, 0))
