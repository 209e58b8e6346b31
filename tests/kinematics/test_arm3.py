"""``jaxfdi.kinematics.arm3``: the element-wise 3-joint solver that ``nearest_reachable`` runs,
against the generic enumeration of every candidate family, and in float32 against float64."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import Arm, Lock
from jaxfdi.kinematics.arm3_ik import COMPACT_MIN
from jaxfdi.kinematics.enumeration import nearest_enumerated
from jaxfdi.kinematics.reach import bucket_rows, compacts, prepare_query, rows_program
from kinematics.cases import ARM, HI, LO, N, fk_np


def _targets_for(arm, masks, theta0, rng):
    """Random targets over the reach box, a third of them FK of configurations with some
    joints at a limit (border points, singular ones), plus the origin and joint positions."""
    L, lo, hi = (np.asarray(x) for x in (arm.lengths, arm.lower, arm.upper))
    n = len(masks)
    t = rng.uniform(-1.2 * L.sum(), 1.2 * L.sum(), (n, 2))
    k = n // 3
    th = rng.uniform(lo, hi, (k, 3))
    at = rng.integers(0, 3, (k, 3))
    th = np.where(masks[:k], theta0[:k], np.where(at == 0, lo, np.where(at == 1, hi, th)))
    phi = np.cumsum(th, -1)
    t[:k] = np.stack([np.sum(L * np.cos(phi), -1), np.sum(L * np.sin(phi), -1)], -1)
    t[k] = 0.0
    t[k + 1] = L[0] * np.array([np.cos(theta0[k + 1, 0]), np.sin(theta0[k + 1, 0])])
    return t


@functools.partial(jax.jit, static_argnums=2)
def _enumerated(arm_arrays, args, tol, dtol):
    return jax.vmap(lambda b, t0, p, r: nearest_enumerated(*arm_arrays, b, t0, p, r, tol, dtol))(*args)


ARMS_3 = {
    "default": ARM,
    "l1 < l2": Arm(lengths=(1.0, 0.5, 0.8)),
    "limits +-pi": Arm(lower=(-np.pi,) * 3, upper=(np.pi,) * 3),
    "limits +-2pi": Arm(lower=(-2 * np.pi,) * 3, upper=(2 * np.pi,) * 3),
    "asymmetric": Arm(lengths=(0.7, 0.9, 0.4), lower=(-0.5, -2.0, 0.3), upper=(2.5, 0.1, 2.9)),
    "fixed joint 2": Arm(lower=(0.0, 0.5, 0.0), upper=(np.pi / 2, 0.5, np.pi / 2)),
}


TRACED = jax.jit(jaxfdi.nearest_reachable)  # one program for every arm (its arrays traced)


@pytest.mark.parametrize("faults, n", [("mixed", 600), ("free", 300), ("mixed", N)])
def test_three_joint_solver_matches_the_enumeration(faults, n):
    """nearest_reachable's element-wise 3-joint solver against the generic enumeration of
    every candidate family and IK sub-problem (enumeration.nearest_enumerated, one target per vmap
    lane): same distances, flags and (up to ties and singular configurations) angles. 600
    mixed and 300 fault-free targets in a block of 1024 (the bucket of a concrete call, where
    every lane is solved), the 600 also through the program of large calls, which gathers the
    fault-free ones apart (``reach.compacts``); N under ``jax.jit`` (no bucket) the small-batch
    path."""
    rng = np.random.default_rng(31 + n)
    for name, arm in ARMS_3.items():
        lo, hi = np.asarray(arm.lower), np.asarray(arm.upper)
        codes = rng.integers(0, 8, n) if faults == "mixed" else np.zeros(n, int)
        masks = ((codes[:, None] >> np.arange(3)) & 1).astype(bool)
        theta0 = rng.uniform(lo, hi, (n, 3))
        current = rng.uniform(lo, hi, (n, 3))
        targets = _targets_for(arm, masks, theta0, rng)
        lock = Lock(masks, theta0)
        fast = (TRACED if n < COMPACT_MIN else jaxfdi.nearest_reachable)(arm, lock, targets, current)
        arm_arrays, args, _, tol, dtol = prepare_query(arm, lock, targets, current)
        ref = _enumerated(arm_arrays, args, float(tol), dtol)
        np.testing.assert_allclose(fast.distance, ref.distance, atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(fast.reachable, ref.reachable, err_msg=name)
        np.testing.assert_array_equal(jaxfdi.is_reachable(arm, lock, targets), fast.reachable, err_msg=name)
        if faults == "mixed" and n >= COMPACT_MIN:
            rows = bucket_rows(n)
            assert not compacts(rows)
            flat = [np.concatenate([np.asarray(a), np.repeat(np.asarray(a)[-1:], rows - n, 0)]) for a in args]
            gathered = rows_program(float(tol), False, None, True)(arm_arrays, flat, dtol)
            np.testing.assert_allclose(np.asarray(gathered.distance)[:n], ref.distance, atol=1e-12, err_msg=name)
            np.testing.assert_array_equal(np.asarray(gathered.reachable)[:n], ref.reachable, err_msg=name)
            np.testing.assert_allclose(np.asarray(gathered.distance)[:n], fast.distance, atol=1e-12, err_msg=name)
        theta = np.asarray(fast.theta)
        assert np.all((theta >= lo - 1e-12) & (theta <= hi + 1e-12)), name
        np.testing.assert_array_equal(theta[masks], np.asarray(lock.theta0)[masks], err_msg=name)
        phi = np.cumsum(theta, -1)
        tip = np.stack([np.sum(np.asarray(arm.lengths) * np.cos(phi), -1), np.sum(np.asarray(arm.lengths) * np.sin(phi), -1)], -1)
        np.testing.assert_allclose(tip, fast.point, atol=1e-12, err_msg=name)
        # the same angles but for ties and singular targets (a few in a hundred here, all on
        # the border or folded; both answers reach the same point)
        same = np.max(np.abs(theta - np.asarray(ref.theta)), -1) < 1e-6
        assert np.mean(same) > 0.97, (name, np.mean(same))


def test_float32_agrees_with_float64_on_a_large_mixed_batch():
    """The float32 solver (polynomial sine, cosine, arctangent, arccosine) against float64."""
    rng = np.random.default_rng(41)
    n = 2048
    masks = rng.integers(0, 2, (n, 3)).astype(bool)
    theta0 = rng.uniform(LO, HI, (n, 3))
    targets = _targets_for(ARM, masks, theta0, rng)
    r64 = jaxfdi.nearest_reachable(ARM, Lock(masks, theta0), targets)
    r32 = jaxfdi.nearest_reachable(ARM, Lock(masks, theta0.astype(np.float32)), targets.astype(np.float32))
    assert r32.distance.dtype == jnp.float32
    d64 = np.asarray(r64.distance)
    np.testing.assert_allclose(r32.distance, d64, atol=5e-5)  # the float32 headroom
    reach32 = np.asarray(r32.reachable)
    assert np.all(reach32[np.asarray(r64.reachable)])  # a wider headroom: reachable stays reachable
    assert not np.any(reach32[d64 > 1e-4])
    np.testing.assert_array_equal(jaxfdi.is_reachable(ARM, Lock(masks, theta0.astype(np.float32)), targets.astype(np.float32)), reach32)
    theta = np.asarray(r32.theta)
    assert np.all((theta >= LO.astype(np.float32)) & (theta <= HI.astype(np.float32)))
    np.testing.assert_allclose(fk_np(theta.astype(float)), np.asarray(r32.point), atol=1e-5)
