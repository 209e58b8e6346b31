"""``jaxfdi.kinematics.geometry``: the chain geometry against numpy (float64), the 2 pi wrap into
the limits against a search over representatives, the zero-safe helpers, and the count of the
candidate families."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfdi.kinematics import geometry as g

EPS = np.finfo(np.float64).eps
LENGTHS = np.array([1.0, 0.8, 0.6])


def test_tip_and_joint_positions_are_the_chain_of_links():
    rng = np.random.default_rng(0)
    theta = rng.uniform(-3, 3, (6, 3))
    phi = np.cumsum(theta, -1)
    want = np.sum(LENGTHS * np.exp(1j * phi), -1)
    np.testing.assert_allclose(np.asarray(g.tip_point(jnp.asarray(LENGTHS), jnp.asarray(theta))), want, rtol=0, atol=8 * EPS)
    th = [jnp.asarray(theta[0, i]) for i in range(3)]
    p, phi1 = g.joint_base(jnp.asarray(LENGTHS), th, 2)  # joint 3's position and phi_1 = th0 + th1
    np.testing.assert_allclose(complex(p), np.sum(LENGTHS[:2] * np.exp(1j * phi[0, :2])), atol=8 * EPS)
    assert float(phi1) == pytest.approx(phi[0, 1], abs=4 * EPS)
    # joint 2 to the tip in the frame of link 2: l2 + l3 e^{i th2}
    w = g.link_chain(jnp.asarray(LENGTHS), th, 1, 3)
    np.testing.assert_allclose(complex(w), LENGTHS[1] + LENGTHS[2] * np.exp(1j * theta[0, 2]), atol=8 * EPS)
    np.testing.assert_allclose(complex(g.cis(jnp.asarray(0.7))), np.exp(0.7j), atol=EPS)
    assert complex(g.real_to_complex(jnp.asarray(2.5))) == 2.5


def brute_wrap(t, lo, hi, ref, tol):
    """The representative t + 2 pi n in [lo - tol, hi + tol] nearest ref, clipped (search over n)."""
    cands = [t + 2 * np.pi * n for n in range(-5, 6) if lo - tol <= t + 2 * np.pi * n <= hi + tol]
    if not cands:
        return None
    return float(np.clip(min(cands, key=lambda c: (abs(c - ref), c)), lo, hi))


def test_wrap_picks_the_representative_in_the_limits_nearest_the_reference():
    rng = np.random.default_rng(1)
    tol = 1e-7
    for _ in range(150):
        lo = rng.uniform(-4, 1)
        hi = lo + rng.choice([0.5, 3.0, 7.0])
        t, ref = rng.uniform(-12, 12), rng.uniform(lo, hi)
        want = brute_wrap(t, lo, hi, ref, tol)
        angle, exists = g.wrap(jnp.asarray(t), lo, hi, ref, tol)
        assert bool(exists) == (want is not None), (t, lo, hi)
        if want is not None:
            assert float(angle) == pytest.approx(want, abs=1e-12), (t, lo, hi, ref)
        angle2, exists2, at_lo, at_hi = g.wrap_clip(jnp.asarray([t]), lo, hi, ref, tol)
        assert bool(exists2[0]) == bool(exists) and float(angle2[0]) == pytest.approx(float(angle), abs=1e-12)
    # an angle a little past a limit (within tol) is clipped onto it, and says so
    angle, exists, at_lo, at_hi = g.wrap_clip(jnp.asarray([np.pi / 2 + 5e-8, -5e-8]), 0.0, np.pi / 2, 0.7, 1e-7)
    np.testing.assert_array_equal(np.asarray(angle), [np.pi / 2, 0.0])
    assert np.all(np.asarray(exists)) and list(np.asarray(at_hi)) == [True, False] and list(np.asarray(at_lo)) == [False, True]


def test_the_zero_safe_helpers_and_their_derivatives():
    z = jnp.asarray([3 + 4j, 0j, -2 + 0j])
    np.testing.assert_allclose(np.asarray(g.abs2(z)), [25.0, 0.0, 4.0])
    np.testing.assert_allclose(np.asarray(g.safe_abs(z)), [5.0, 0.0, 2.0])
    np.testing.assert_allclose(np.asarray(g.safe_arg(z)), [np.angle(3 + 4j), 0.0, np.pi])
    np.testing.assert_allclose(np.asarray(g.safe_arccos(jnp.asarray([-2.0, -1.0, 0.5, 1.0, 3.0]))), [np.pi, np.pi, np.arccos(0.5), 0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(g.safe_div(jnp.asarray([1.0, 2.0]), jnp.asarray([0.0, 4.0]))), [0.0, 0.5])
    for fn in (lambda x: g.safe_abs(jax.lax.complex(x, 0.0)), lambda x: g.safe_arg(jax.lax.complex(x, 0.0)), g.safe_arccos, lambda x: g.safe_div(1.0, x)):
        assert np.isfinite(float(jax.grad(fn)(0.0)))
    assert np.isfinite(float(jax.grad(g.safe_arccos)(1.0))) and np.isfinite(float(jax.grad(g.safe_arccos)(-1.5)))


def test_fixed_joints_are_blocked_at_their_limit_and_the_tolerances_follow_the_dtype():
    lo, hi = jnp.asarray([0.0, 0.5, 0.0]), jnp.asarray([1.0, 0.5, 1.0])
    blocked, theta0 = g.with_fixed_joints(jnp.asarray([[True, False, False], [False, False, False]]), jnp.asarray([0.3, 0.0, 0.0]), lo, hi)
    np.testing.assert_array_equal(np.asarray(blocked), [[True, True, False], [False, True, False]])
    np.testing.assert_array_equal(np.asarray(theta0), [[0.3, 0.5, 0.0], [0.3, 0.5, 0.0]])
    assert g.tolerances(jnp.float64) == (1e-7, 1e-10) and g.tolerances(jnp.float32) == (1e-3, 2e-5)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_joint_groups_enumerate_every_family_once(n):
    groups = g.joint_groups(n)
    assert [len(i) for i, _, _ in groups] == sorted(len(s) for k in range(n + 1) for s in itertools.combinations(range(n), k))
    for interior, combos, folds in groups:
        # each joint outside the interior set at A or B, each interior joint after the first folded or straight
        assert combos.shape == (2 ** (n - len(interior)) * 2 ** max(len(interior) - 1, 0), n)
        assert np.all(combos[:, list(interior)] == 2) and np.all(np.isin(np.delete(combos, list(interior), 1), [0, 1]))
        rows = {tuple(c) + tuple(f) for c, f in zip(combos, folds)}
        assert len(rows) == len(combos)  # no family twice
    # the families of n joints, counted by hand: 2 + 1; 4 + 4 + 2; 8 + 12 + 12 + 4
    assert sum(len(c) for _, c, _ in groups) == {1: 3, 2: 10, 3: 36}[n]
