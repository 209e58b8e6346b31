"""``jaxfdi.kinematics.arm3_ik``: the two-joint inverse kinematics of stacked rows against the
chain it inverts (numpy complex, float64), the first-best selection against a plain loop, and
the compaction that solves only the masked lanes."""

import jax.numpy as jnp
import numpy as np

from jaxfdi.kinematics.arm3_ik import compacted, first_best, ik_rows


def test_first_best_is_the_first_least_ok_score():
    rng = np.random.default_rng(0)
    n, k = 200, 5
    ok = rng.random((k, n)) < 0.6
    score = rng.integers(0, 4, (k, n)).astype(float)  # ties on purpose: the first option wins
    vals = rng.normal(size=(k, 2, n))
    got = first_best([(jnp.asarray(ok[i]), jnp.asarray(score[i]), (jnp.asarray(vals[i, 0]), jnp.asarray(vals[i, 1]))) for i in range(k)])
    want = np.empty((2, n))
    for b in range(n):
        good = [i for i in range(k) if ok[i, b]]
        i = min(good, key=lambda i: (score[i, b], i)) if good else 0  # none ok: the first option's values
        want[:, b] = vals[i, :, b]
    np.testing.assert_array_equal(np.stack([np.asarray(v) for v in got]), want)


def test_compacted_solves_the_masked_lanes_either_way():
    def fn(x, y):
        return (x + y, x * y, x - y), x > y

    rng = np.random.default_rng(1)
    x, y = (jnp.asarray(rng.normal(size=64)) for _ in range(2))
    full, flag = fn(x, y)
    for n_set in (10, 40):  # up to 64 / 8 + 64 / 32 = 10 lanes are gathered apart; more: every lane solved
        mask = np.zeros(64, bool)
        mask[rng.choice(64, n_set, replace=False)] = True
        vals, got_flag = compacted(jnp.asarray(mask), fn, (x, y))
        for v, w in zip(vals, full):
            np.testing.assert_array_equal(np.asarray(v)[mask], np.asarray(w)[mask])
        np.testing.assert_array_equal(np.asarray(got_flag)[mask], np.asarray(flag)[mask])


def test_two_joint_rows_invert_their_chain_with_both_elbows():
    # e^{i th_a} (u + e^{i (c + th_b)} w) = q for two links l1, l2 (u = l1, w = l2, c = 0), wide limits
    l1, l2 = 1.0, 0.6
    rng = np.random.default_rng(2)
    th = rng.uniform([-2.5, 0.2], [2.5, 2.8], (8, 2))
    q = l1 * np.exp(1j * th[:, 0]) + l2 * np.exp(1j * (th[:, 0] + th[:, 1]))
    q[-1] = 2.0  # out of reach: no hit
    row = lambda v: jnp.asarray(np.broadcast_to(v, (1, 8)), jnp.float64)  # noqa: E731
    pair = lambda z: (row(np.real(z)), row(np.imag(z)))  # noqa: E731
    lim = (jnp.asarray(-np.pi), jnp.asarray(np.pi), pair(np.exp(-1j * np.pi)), pair(np.exp(1j * np.pi)))
    ta, tb, hit, motion = ik_rows(pair(q), pair(l1), pair(l2), pair(1.0), row(0.0), row(0.0), pair(1.0), lim, lim, row(0.0), row(0.0), 1e-7, 1e-10)
    ta, tb, hit = np.asarray(ta)[:, 0], np.asarray(tb)[:, 0], np.asarray(hit)[:, 0]
    assert ta.shape == (2, 8)
    np.testing.assert_array_equal(hit[:, :-1], True)
    assert not np.any(hit[:, -1])
    tip = l1 * np.exp(1j * ta) + l2 * np.exp(1j * (ta + tb))
    np.testing.assert_allclose(tip[:, :-1], np.broadcast_to(q[:-1], (2, 7)), atol=1e-12)
    np.testing.assert_allclose(tb[0, :-1], th[:-1, 1], atol=1e-9)  # elbow +1: the configuration the targets came from
    np.testing.assert_allclose(tb[1, :-1], -th[:-1, 1], atol=1e-9)  # elbow -1: its mirror
    np.testing.assert_allclose(np.asarray(motion)[:, 0], ta**2 + tb**2, rtol=1e-14)  # squared distance from the references (0)
