"""Exact kinematics (``jaxfdi.kinematics.reach``: ``nearest_reachable``, ``is_reachable``) against an
independent brute force, properties, gradients and the checks of their inputs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads
from scipy.optimize import minimize

jax.config.update("jax_enable_x64", True)
import jaxfdi  # noqa: E402
from jaxfdi import Arm, Lock  # noqa: E402
from kinematics.cases import ARM, HI, LO, MASKS, L, N, fk_np, random_lock  # noqa: E402


def brute_nearest(mask, theta0, target, n_grid=41, n_refine=3):
    """Dense grid over the free joints, then bounded L-BFGS-B from the best grid points."""
    free = [i for i in range(3) if not mask[i]]
    full = lambda x: np.where(mask, theta0, 0.0) + np.zeros(3)  # noqa: E731

    def theta_of(x):
        th = np.array(theta0, float)
        th[free] = x
        return th

    if not free:
        th = np.array(theta0, float)
        return np.linalg.norm(fk_np(th) - target), th
    grids = np.meshgrid(*[np.linspace(LO[i], HI[i], n_grid) for i in free], indexing="ij")
    X = np.stack([g.ravel() for g in grids], -1)
    TH = np.broadcast_to(np.asarray(theta0, float), (len(X), 3)).copy()
    TH[:, free] = X
    d = np.linalg.norm(fk_np(TH) - target, axis=-1)
    best = np.argsort(d)[:n_refine]
    del full

    def f(x):
        th = theta_of(x)
        phi = np.cumsum(th)
        T = fk_np(th)
        r = T - target
        # dT/dtheta_i = sum_{j>=i} l_j (-sin phi_j, cos phi_j)
        jac = np.stack([np.cumsum((-L * np.sin(phi))[::-1])[::-1], np.cumsum((L * np.cos(phi))[::-1])[::-1]], 0)
        return float(r @ r), 2 * (jac.T @ r)[free]

    out_d, out_th = np.inf, None
    for k in best:
        res = minimize(f, X[k], jac=True, method="L-BFGS-B", bounds=[(LO[i], HI[i]) for i in free], options={"ftol": 1e-20, "gtol": 1e-14, "maxiter": 500})
        dd = float(np.sqrt(max(res.fun, 0.0)))
        if dd < out_d:
            out_d, out_th = dd, theta_of(res.x)
    return out_d, out_th


# ----------------------------------------------------------------------------- exactness


@pytest.mark.parametrize("code", range(8))
def test_nearest_matches_brute_force(code):
    rng = np.random.default_rng(100 + code)
    mask = MASKS[code]
    for _ in range(2):
        lock = random_lock(rng, mask)
        targets = rng.uniform([-1.5, -1.0], [2.6, 2.6], (N, 2))
        res = jaxfdi.nearest_reachable(ARM, lock, targets)
        theta = np.asarray(res.theta)
        assert np.all(theta >= LO - 1e-12) and np.all(theta <= HI + 1e-12)
        np.testing.assert_allclose(theta[:, mask], np.broadcast_to(lock.theta0[mask], theta[:, mask].shape), atol=1e-15)
        np.testing.assert_allclose(fk_np(theta), np.asarray(res.point), atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(np.asarray(res.point) - targets, axis=-1), res.distance, atol=1e-12)
        for t, d, reach in zip(targets, np.asarray(res.distance), np.asarray(res.reachable)):
            bd, _ = brute_nearest(mask, lock.theta0, t)
            assert d <= bd + 1e-9, (code, t, d, bd)
            assert abs(d - bd) <= 1e-9, (code, t, d, bd)
            if bd > 1e-6:
                assert not reach
            if reach:
                assert d <= 1e-9


@pytest.mark.parametrize("code", range(8))
def test_reachable_flag_and_ik(code):
    """FK of random free configurations is reachable; targets far from the zone are not."""
    rng = np.random.default_rng(200 + code)
    mask = MASKS[code]
    lock = random_lock(rng, mask)
    th = np.where(mask, lock.theta0, rng.uniform(LO, HI, (N, 3)))
    inside = fk_np(th)
    assert bool(jnp.all(jaxfdi.is_reachable(ARM, lock, inside)))
    current = np.clip(th + rng.normal(0, 0.05, th.shape), LO, HI)
    res = jaxfdi.nearest_reachable(ARM, lock, inside, current)
    assert bool(jnp.all(res.reachable))
    np.testing.assert_allclose(res.point, inside, atol=1e-10)
    np.testing.assert_allclose(res.distance, 0.0, atol=1e-10)
    if 1 <= (~mask).sum() <= 2:
        # at most 2 IK branches: the answer moves the joints no more than the generating one
        motion = np.sum((np.asarray(res.theta) - current) ** 2, -1)
        assert np.all(motion <= np.sum((th - current) ** 2, -1) + 1e-12)
    far = rng.uniform([-1.5, -1.0], [2.6, 2.6], (N, 2))
    bd = np.array([brute_nearest(mask, lock.theta0, t, n_grid=25, n_refine=2)[0] for t in far])
    flags = np.asarray(jaxfdi.is_reachable(ARM, lock, far))
    assert not np.any(flags[bd > 1e-6])


def test_redundant_reachability_is_exact_near_inner_border():
    """Fault-free: points just inside and just outside a border arc (not a grid artefact)."""
    lock = Lock.free()
    rng = np.random.default_rng(3)
    th = rng.uniform(LO + 0.1, HI - 0.1, (N, 3))
    for j in range(3):  # put one joint at a limit: a point on a candidate border surface
        th_j = th.copy()
        th_j[:, j] = LO[j]
        p = fk_np(th_j)
        res = jaxfdi.nearest_reachable(ARM, lock, p)
        assert bool(jnp.all(res.reachable))
    # targets outside: brute force and exact agree to 1e-9 (checked above); here the sweep's
    # intervals: a point reachable only for a narrow theta_1 window
    p = fk_np(np.array([np.pi / 2, 1e-4, 1e-4]))
    assert bool(jaxfdi.is_reachable(ARM, lock, p))
    assert not bool(jaxfdi.is_reachable(ARM, lock, p * 1.001))


def test_nearest_theta_blocked_and_float_mask_and_batching():
    rng = np.random.default_rng(5)
    masks = np.stack([MASKS[c] for c in rng.integers(0, 8, N)])
    theta0 = rng.uniform(LO, HI, (N, 3))
    targets = rng.uniform(-1, 2.5, (N, 2))
    batched = jaxfdi.nearest_reachable(ARM, Lock(masks, theta0), targets)
    floats = jaxfdi.nearest_reachable(ARM, Lock(masks.astype(float), theta0), targets)
    np.testing.assert_allclose(batched.distance, floats.distance, atol=0)
    for i in range(N):  # one bucket (SMALL_ROWS rows), one program: bitwise
        one = jaxfdi.nearest_reachable(ARM, Lock(masks[i], theta0[i]), targets[i])
        np.testing.assert_array_equal(one.distance, batched.distance[i])
        np.testing.assert_array_equal(one.theta, batched.theta[i])
    # leading axes broadcast: one lock, (4, 6) targets
    grid = targets.reshape(2, N // 2, 2)
    out = jaxfdi.nearest_reachable(ARM, Lock(masks[0], theta0[0]), grid)
    assert out.point.shape == (2, N // 2, 2) and out.theta.shape == (2, N // 2, 3) and out.distance.shape == (2, N // 2)
    np.testing.assert_allclose(out.distance.reshape(-1), jaxfdi.nearest_reachable(ARM, Lock(masks[0], theta0[0]), targets).distance, atol=1e-14)


def test_concrete_batches_are_padded_to_few_bucket_sizes_sharing_programs():
    from jaxfdi.kinematics.arm3_ik import COMPACT_MIN
    from jaxfdi.kinematics.reach import BLOCK, COMPACT_BLOCKS, SMALL_ROWS, bucket_rows, compacts

    assert SMALL_ROWS < COMPACT_MIN <= BLOCK
    assert [bucket_rows(n) for n in (0, 1, SMALL_ROWS, SMALL_ROWS + 1, BLOCK + 1, 16 * BLOCK + 1)] == [
        SMALL_ROWS,
        SMALL_ROWS,
        SMALL_ROWS,
        BLOCK,
        2 * BLOCK,
        17 * BLOCK,
    ]
    assert bucket_rows(1, 2) == 2 * BLOCK  # a split is in whole blocks
    sizes = range(SMALL_ROWS + 1, 10**6, 997)
    for n in sizes:
        for d in (1, 2, 3):
            rows = bucket_rows(n, d)
            assert rows % (d * BLOCK) == 0 and n <= rows <= max(n * 17 / 16, d * 16 * BLOCK), (n, d, rows)
    assert len({bucket_rows(n) for n in sizes}) <= 16 + 16 * 6  # 1 to 16 blocks, then 16 per octave up to 977
    # the fault-free targets are gathered apart from COMPACT_BLOCKS blocks per device (a smaller
    # program below: the demo's border samples, 2 x 3492 targets, compile about half as long)
    assert [compacts(bucket_rows(n)) for n in (SMALL_ROWS, 3492, (COMPACT_BLOCKS - 1) * BLOCK, COMPACT_BLOCKS * BLOCK, 10**6)] == [
        False,
        False,
        False,
        True,
        True,
    ]
    assert not compacts(bucket_rows(9000, 2), 2) and compacts(bucket_rows(2 * COMPACT_BLOCKS * BLOCK, 2), 2)
    rng = np.random.default_rng(8)
    n = 300
    masks = np.stack([MASKS[c] for c in rng.integers(0, 8, n)])
    theta0, targets = rng.uniform(LO, HI, (n, 3)), rng.uniform(-1, 2.5, (n, 2))
    whole = jaxfdi.nearest_reachable(ARM, Lock(masks, theta0), targets)
    small = jaxfdi.nearest_reachable(ARM, Lock(masks[:7], theta0[:7]), targets[:7])
    compiled = []  # the solver's programs compiled by the next calls (tiny pad and trim programs aside)
    listen = lambda event, secs, fun_name="", **kw: compiled.append(fun_name) if event.endswith("backend_compile_duration") else None  # noqa: E731
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:  # other sizes in the same buckets
        part = jaxfdi.nearest_reachable(ARM, Lock(masks[:250], theta0[:250]), targets[:250])
        one = jaxfdi.nearest_reachable(ARM, Lock(masks[3], theta0[3]), targets[3])
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert "jit(solve_rows)" not in compiled and "jit(_padded)" in compiled, compiled
    for name in ("point", "theta", "distance", "reachable"):  # a target's answer is not the batch's
        got = np.asarray(getattr(whole, name))
        np.testing.assert_array_equal(getattr(part, name), got[:250], err_msg=name)  # the same program: bitwise
        np.testing.assert_array_equal(getattr(one, name), getattr(small, name)[3], err_msg=name)
        # the small program against the block's: other programs, so to float64 rounding
        np.testing.assert_allclose(np.asarray(getattr(small, name), float), got[:7].astype(float), rtol=0, atol=1e-12, err_msg=name)


def test_traced_lock_inside_jit_vmap_scan_and_float32():
    rng = np.random.default_rng(6)
    masks = np.stack([MASKS[c] for c in range(8)])
    theta0 = rng.uniform(LO, HI, (8, 3))
    targets = rng.uniform(-1, 2.5, (8, 2))
    expect = jaxfdi.nearest_reachable(ARM, Lock(masks, theta0), targets)

    @jax.jit
    def run(masks, theta0, targets):
        def step(carry, x):
            m, t0, p = x
            r = jaxfdi.nearest_reachable(ARM, Lock(m, t0), p)
            return carry + r.distance, (r.distance, jaxfdi.is_reachable(ARM, Lock(m, t0), p))

        return jax.lax.scan(step, 0.0, (masks, theta0, targets))[1]

    d, reach = jax.vmap(run)(masks[None], theta0[None], targets[None])
    np.testing.assert_allclose(d[0], expect.distance, atol=1e-12)
    np.testing.assert_array_equal(reach[0], expect.reachable)
    arm32 = Arm()
    r32 = jax.jit(lambda m, t0, p: jaxfdi.nearest_reachable(arm32, Lock(m, t0), p))(masks, theta0.astype(np.float32), targets.astype(np.float32))
    assert r32.distance.dtype == jnp.float32
    np.testing.assert_allclose(r32.distance, expect.distance, atol=2e-5)


def test_ties_broken_by_least_motion():
    """Joint 1 blocked at 0, target far below the x axis... use a symmetric case: one free joint
    whose circle is equidistant; here two free joints reach the target with two elbows."""
    lock = Lock.from_joints({1: 0.0})
    p = fk_np(np.array([0.0, 0.6, 0.5]))
    near_a = jaxfdi.nearest_reachable(ARM, lock, p, current=np.array([0.0, 0.6, 0.5]))
    np.testing.assert_allclose(near_a.theta, [0.0, 0.6, 0.5], atol=1e-10)


# ----------------------------------------------------------------------------- properties


@settings(max_examples=25, deadline=None)
@given(
    code=st.integers(0, 7),
    t0=st.lists(st.floats(0, np.pi / 2), min_size=3, max_size=3),
    x=st.floats(-2.5, 2.5),
    y=st.floats(-2.5, 2.5),
    seed=st.integers(0, 2**31 - 1),
)
def test_property_nearest_never_farther_than_sampled(code, t0, x, y, seed):
    mask = MASKS[code]
    lock = Lock(mask, np.where(mask, t0, 0.0))
    target = np.array([x, y])
    res = jaxfdi.nearest_reachable(ARM, lock, target)
    th = np.where(mask, lock.theta0, np.random.default_rng(seed).uniform(LO, HI, (256, 3)))
    sampled = np.linalg.norm(fk_np(th) - target, axis=-1)
    assert float(res.distance) <= sampled.min() + 1e-12
    assert np.all(np.asarray(res.theta) >= LO - 1e-12) and np.all(np.asarray(res.theta) <= HI + 1e-12)


@settings(max_examples=25, deadline=None)
@given(
    code=st.integers(0, 7),
    th=st.lists(st.floats(0, np.pi / 2), min_size=3, max_size=3),
)
def test_property_reachable_target_returns_itself(code, th):
    mask = MASKS[code]
    th = np.asarray(th)
    lock = Lock(mask, np.where(mask, th, 0.0))
    p = fk_np(th)
    res = jaxfdi.nearest_reachable(ARM, lock, p)
    assert bool(res.reachable)
    np.testing.assert_allclose(res.point, p, atol=1e-9)
    assert bool(jaxfdi.is_reachable(ARM, lock, p))


# ----------------------------------------------------------------------------- gradients


def _dist(target, theta0, mask):
    return jaxfdi.nearest_reachable(ARM, Lock(mask, theta0), target).distance


@pytest.mark.parametrize(
    "target, mask, theta0",
    [
        ([0.0, 0.0], [False, False, False], [0.0, 0.0, 0.0]),  # the origin
        ([0.0, 0.0], [True, False, False], [0.3, 0.0, 0.0]),
        ([2.4, 0.0], [False, False, False], [0.0, 0.0, 0.0]),  # fully stretched (singular)
        ([2.4, 0.0], [False, False, True], [0.0, 0.0, 0.0]),
        ([1.8, 0.0], [False, False, True], [0.0, 0.0, 0.0]),  # on the border (l1 + l2)
        (list(fk_np(np.array([0.0, 0.0, 0.4]))), [True, False, False], [0.0, 0.0, 0.0]),
        (list(fk_np(np.array([0.5, 0.0, 0.0]))), [False, True, True], [0.0, 0.0, 0.0]),  # border + singular
        ([1.0, 0.0], [True, True, True], [0.0, 0.0, 0.0]),  # on the joint-2 position
        ([1.0, 0.8], [True, False, False], [0.0, 0.0, 0.0]),
    ],
)
def test_gradients_finite_everywhere(target, mask, theta0):
    target, theta0, mask = np.asarray(target, float), np.asarray(theta0, float), np.asarray(mask)
    g_t, g_0 = jax.grad(_dist, argnums=(0, 1))(target, theta0, mask)
    assert np.all(np.isfinite(g_t)) and np.all(np.isfinite(g_0))


def test_gradients_match_finite_differences_where_smooth():
    rng = np.random.default_rng(9)
    for code in (1, 2, 4, 3, 6, 7, 0):
        mask = MASKS[code]
        theta0 = np.where(mask, rng.uniform(0.2, 1.3, 3), 0.0)
        for target in ([2.2, 1.4], [-0.6, 0.4], [1.2, -0.7]):
            target = np.asarray(target)
            if float(_dist(target, theta0, mask)) < 1e-3:
                continue
            check_grads(lambda t, a, mask=mask: _dist(t, a, mask), (target, theta0), order=1, modes=["rev"], eps=1e-6)
    # the distance gradient of an unreachable target is the unit vector from the point to it
    res = jaxfdi.nearest_reachable(ARM, Lock.from_joints({3: 0.0}), np.array([2.5, 1.5]))
    g = jax.grad(lambda t: _dist(t, np.zeros(3), np.array([False, False, True])))(np.array([2.5, 1.5]))
    np.testing.assert_allclose(g, (np.array([2.5, 1.5]) - res.point) / res.distance, atol=1e-10)


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(target=[np.nan, 0.0]), "target must be finite"),
        (dict(target=[np.inf, 0.0]), "target must be finite"),
        (dict(target=[1.0, 0.0, 0.0]), "target must have shape"),
        (dict(lock=Lock(np.array([True, False, False]), np.array([2.0, 0, 0]))), "outside its limits"),
        (dict(current=[0.0, 0.0]), "current must have shape"),
        (dict(current=[np.nan, 0.0, 0.0]), "current must be finite"),
    ],
)
def test_bad_input(kwargs, match):
    args = dict(lock=Lock.free(), target=[1.0, 1.0], current=None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        jaxfdi.nearest_reachable(ARM, args["lock"], args["target"], args["current"])
    if args["current"] is None:
        with pytest.raises(ValueError, match=match):
            jaxfdi.is_reachable(ARM, args["lock"], args["target"])


def test_bad_joint_index_and_arm_size():
    with pytest.raises(ValueError, match=r"lock joint must be an integer in \[1, 3\]"):
        Lock.from_joints({4: 0.0})
    with pytest.raises(ValueError, match="1 to 3 joints"):
        jaxfdi.nearest_reachable(Arm(lengths=(1.0, 1, 1, 1), lower=0.0, upper=1.0), Lock.free(4), [1.0, 0.0])
    with pytest.raises(ValueError, match=r"lock.mask and lock.theta0 must have shape \(\.\.\., 3\)"):
        jaxfdi.is_reachable(ARM, Lock.free(2), [1.0, 0.0])


# ----------------------------------------------------------------------------- every core

# a user's script: numpy inputs, a plain call (float32), then the chunked version at the same
# row count (one compiled program); affinity pinned to 2 cores so the split is the same anywhere
CORES_SCRIPT = """
import os, sys
os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:2])
import numpy as np
import jaxfdi
arm, n = jaxfdi.Arm(), 4500  # > 2 devices x 2 blocks of 1024, not a multiple: padded
rng = np.random.default_rng(0)
mask = rng.integers(0, 2, (n, 3)).astype(bool)
theta0 = rng.uniform(arm.lower, arm.upper, (n, 3)).astype(np.float32)
target = rng.uniform([-1.5, -1.0], [2.6, 2.6], (n, 2)).astype(np.float32)
current = rng.uniform(arm.lower, arm.upper, (n, 3)).astype(np.float32)
r = jaxfdi.nearest_reachable(arm, jaxfdi.Lock(mask, theta0), target, current)
import jax
theta, reach, dist = jaxfdi.kinematics.nearest_chunked(arm, mask, theta0, target, current, size=n // jax.local_device_count())
np.savez(sys.argv[1], devices=len(jax.local_devices()), spread=len(r.distance.sharding.device_set), point=r.point, theta=r.theta, distance=r.distance, reachable=r.reachable,
         chunked_theta=theta, chunked_reachable=reach, chunked_distance=dist)
"""


def test_plain_call_uses_every_core_with_the_same_numbers(tmp_path):
    import os
    import subprocess
    import sys

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs 2 cores")
    from jaxfdi.cores import CPU_FLAGS

    drop = ("XLA_FLAGS", "JAXFDI_KEEP_XLA_FLAGS", "JAXFDI_CPU", "JAX_ENABLE_X64")
    env = {k: v for k, v in os.environ.items() if k not in drop} | {"JAX_PLATFORMS": "cpu"}
    # the opt-out with jaxfdi's kernel flags, so only the device split differs (XLA's default
    # emitters alone move float32 results by an ulp: 2.4e-7 m in the points here)
    same_kernels = " ".join(f"--{k}={v}" for k, v in CPU_FLAGS.items())
    runs = {"all": {}, "keep": {"JAXFDI_CPU": "keep", "XLA_FLAGS": same_kernels}}
    procs = {
        k: subprocess.Popen([sys.executable, "-c", CORES_SCRIPT, str(tmp_path / f"{k}.npz")], env=env | extra, stderr=subprocess.PIPE, text=True)
        for k, extra in runs.items()
    }
    try:
        for k, p in procs.items():  # both at once: each compiles on one thread
            _, err = p.communicate(timeout=300)
            assert p.returncode == 0, (k, err)
    finally:  # none left running after a failure
        for p in procs.values():
            p.kill()
            p.wait()
    split, keep = (np.load(tmp_path / f"{k}.npz") for k in runs)
    assert int(split["devices"]) == 2 and int(keep["devices"]) == 1  # JAXFDI_CPU=keep: XLA's one device
    assert int(split["spread"]) == 2  # the targets were split over both
    for name in ("point", "theta", "distance", "reachable"):  # the same element-wise solver: bitwise
        np.testing.assert_array_equal(split[name], keep[name], err_msg=name)
    for name in ("theta", "distance", "reachable"):
        np.testing.assert_array_equal(split["chunked_" + name], keep[name], err_msg=name)
        np.testing.assert_array_equal(keep["chunked_" + name], keep[name], err_msg=name)
    assert 0.05 < keep["reachable"].mean() < 0.95  # a mixed batch: both kinds of answer compared


def test_split_only_for_several_devices_and_large_batches():
    from jaxfdi.kinematics.reach import BLOCK, SPLIT_BLOCKS, chunk_rows, split_devices

    two = ("cpu:0", "cpu:1")  # any hashable stand-ins: only the count matters
    assert split_devices(SPLIT_BLOCKS * BLOCK * 2, two) == two
    assert split_devices(SPLIT_BLOCKS * BLOCK * 2 - 1, two) == ()
    assert split_devices(10**7, two[:1]) == ()
    assert chunk_rows(4096) == 4096 * jax.local_device_count()  # size rows per device


def test_all_cores_only_for_concrete_inputs(monkeypatch):
    from jaxfdi.kinematics import reach

    calls = []
    monkeypatch.setattr(reach, "use_all_cores", lambda: calls.append(1))
    assert reach.all_cores(ARM, Lock.free(), np.zeros(2), np.zeros(3)) and calls == [1]
    seen = []

    def traced(t, theta0):  # under a user's trace: the caller's program decides the devices
        seen.append(reach.all_cores(ARM, Lock(np.zeros(3, bool), np.zeros(3)), t))
        seen.append(reach.all_cores(ARM, Lock(np.zeros(3, bool), theta0), np.zeros(2)))
        return t

    jax.jit(traced)(jnp.zeros(2), jnp.zeros(3))
    assert seen == [False, False] and calls == [1]
