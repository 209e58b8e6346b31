"""``jaxfdi.kinematics.pairs``: complex numbers as ``(x, y)`` pairs of real arrays against numpy's
complex arithmetic (float64), ``arg`` and ``norm`` safe at zero."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi.kinematics import pairs

EPS = np.finfo(np.float64).eps


def pair(z):
    return (jnp.asarray(z.real), jnp.asarray(z.imag))


def as_complex(p):
    return np.asarray(p[0]) + 1j * np.asarray(p[1])


def test_products_differences_and_selection_are_numpys_complex_arithmetic():
    rng = np.random.default_rng(0)
    a, b = (rng.normal(size=(4, 5)) + 1j * rng.normal(size=(4, 5)) for _ in range(2))
    np.testing.assert_allclose(as_complex(pairs.mul(pair(a), pair(b))), a * b, rtol=4 * EPS)
    np.testing.assert_allclose(as_complex(pairs.mul_conj(pair(a), pair(b))), a * np.conj(b), rtol=4 * EPS)
    np.testing.assert_array_equal(as_complex(pairs.sub(pair(a), pair(b))), a - b)
    np.testing.assert_allclose(np.asarray(pairs.r2(pair(a))), np.abs(a) ** 2, rtol=4 * EPS)
    np.testing.assert_allclose(np.asarray(pairs.norm(pair(a))), np.abs(a), rtol=4 * EPS)
    np.testing.assert_allclose(np.asarray(pairs.arg(pair(a))), np.angle(a), rtol=0, atol=4 * EPS)
    c = a.real > 0
    np.testing.assert_array_equal(as_complex(pairs.sel(jnp.asarray(c), pair(a), pair(b))), np.where(c, a, b))
    # broadcasting: one factor against a row of them
    np.testing.assert_allclose(as_complex(pairs.mul(pair(a[:1]), pair(b))), a[:1] * b, rtol=4 * EPS)


def test_cis_stacking_and_rows():
    t = np.linspace(-7.0, 7.0, 29)
    np.testing.assert_allclose(as_complex(pairs.cis_xy(jnp.asarray(t))), np.exp(1j * t), rtol=0, atol=4 * EPS)
    zs = [np.exp(1j * t[:5] * k) for k in range(3)]
    stacked = pairs.stack_pairs([pair(z) for z in zs])
    assert stacked[0].shape == (3, 5)
    np.testing.assert_array_equal(as_complex(stacked), np.stack(zs))
    r = pairs.row(pair(zs[1]))
    assert r[0].shape == (1, 5) and np.array_equal(as_complex(r)[0], zs[1])


def test_arg_and_norm_at_zero_are_zero_with_finite_derivatives():
    zero = (jnp.zeros(3), jnp.zeros(3))
    assert not np.any(np.asarray(pairs.arg(zero))) and not np.any(np.asarray(pairs.norm(zero)))
    g_arg = jax.grad(lambda x, y: pairs.arg((x, y)), argnums=(0, 1))(0.0, 0.0)
    g_norm = jax.grad(lambda x, y: pairs.norm((x, y)), argnums=(0, 1))(0.0, 0.0)
    assert all(np.isfinite(float(g)) for g in g_arg + g_norm)
    # away from zero: d|z|/dx = x / |z|
    gx, gy = jax.grad(lambda x, y: pairs.norm((x, y)), argnums=(0, 1))(3.0, 4.0)
    np.testing.assert_allclose([float(gx), float(gy)], [0.6, 0.8], rtol=4 * EPS)
    # arg on the negative real axis is pi, the principal value in (-pi, pi]
    assert float(pairs.arg((jnp.asarray(-2.0), jnp.asarray(0.0)))) == np.pi
