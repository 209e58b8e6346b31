"""Exact reachability and the exact nearest reachable point for a lock (step 4), on any
batch shape, plus fixed-size chunked versions for long lists of points.

Called with concrete inputs (not under a user's trace) they use every core as ``simulate``
does: ``jaxfdi.cores.use_all_cores()`` before any JAX work (one device per core unless
someone chose a layout; ``JAXFDI_CPU=keep`` opts out), and a large batch is split over the
local devices with the same numbers, bitwise; the batch is padded to one of a few bucket
sizes, so a new batch size seldom compiles a new program. Under a trace the caller's program
decides.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxfdi._validation import as_float_array, is_concrete
from jaxfdi.batching import Progress, map_chunks
from jaxfdi.compilecache import SavedProgram
from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import Lock, validate_lock
from jaxfdi.cores import use_all_cores
from jaxfdi.kinematics.arm3 import nearest_arm3
from jaxfdi.kinematics.enumeration import nearest_enumerated
from jaxfdi.kinematics.geometry import MAX_JOINTS, NearestResult, tolerances, with_fixed_joints


def prepare_query(arm: Arm, lock: Lock, target, current):
    """Validates concrete inputs, picks the dtype, broadcasts the batch axes."""
    n = int(np.shape(arm.lengths)[-1])
    if not 1 <= n <= MAX_JOINTS:
        raise ValueError(f"the kinematics functions support arms of 1 to {MAX_JOINTS} joints, got {n}")
    if is_concrete(target):
        t = as_float_array("target", target)
        if t.ndim < 1 or t.shape[-1] != 2:
            raise ValueError(f"target must have shape (..., 2) (x, y in m), got {t.shape}")
    if np.shape(lock.mask)[-1:] != (n,) or np.shape(lock.theta0)[-1:] != (n,):
        raise ValueError(f"lock.mask and lock.theta0 must have shape (..., {n}), got {np.shape(lock.mask)} and {np.shape(lock.theta0)}")
    validate_lock(arm, lock)
    if current is not None:
        if is_concrete(current):
            as_float_array("current", current)
        if np.shape(current)[-1:] != (n,):
            raise ValueError(f"current must have shape (..., {n}) (joint angles in rad), got {np.shape(current)}")
    target = jnp.asarray(target)
    dtype = jnp.result_type(target.dtype, float) if not jnp.issubdtype(target.dtype, jnp.floating) else target.dtype
    target = target.astype(dtype)
    lengths = jnp.asarray(arm.lengths, dtype)
    lo = jnp.asarray(arm.lower, dtype)
    hi = jnp.asarray(arm.upper, dtype)
    mask = jnp.asarray(lock.mask)
    blocked = mask if mask.dtype == jnp.bool_ else mask > 0.5
    blocked, theta0 = with_fixed_joints(blocked, jnp.asarray(lock.theta0, dtype), lo, hi)
    if current is None:
        current = jnp.broadcast_to(0.5 * (lo + hi), (n,))  # no preference: the middle of the box
    current = jnp.asarray(current, dtype)
    ref = jnp.where(blocked, theta0, current)
    batch = jnp.broadcast_shapes(target.shape[:-1], blocked.shape[:-1], theta0.shape[:-1], ref.shape[:-1])
    args = (
        jnp.broadcast_to(blocked, batch + (n,)),
        jnp.broadcast_to(theta0, batch + (n,)),
        jnp.broadcast_to(target, batch + (2,)),
        jnp.broadcast_to(ref, batch + (n,)),
    )
    ang_tol, d_tol = tolerances(dtype)
    dtol = d_tol * jnp.maximum(jnp.sum(lengths), 1.0)
    return (lengths, lo, hi), args, batch, ang_tol, dtol


# targets per vectorised block of the 3-joint solver: the intermediate arrays of one block
# stay in a core's cache (smaller ones pay XLA's per-kernel overhead more often; the
# measurement behind the size is in docs/performance.md)
BLOCK = 1024
# a small concrete batch's rows (``bucket_rows``): below arm3_ik.COMPACT_MIN, so the smaller program
SMALL_ROWS = 128


def _solve3(arm_arrays, b, t0, p, r, tol, dtol, reachable_only, compact):
    """:func:`nearest_arm3` on joint-major arrays ``b, t0, r (3, ...)``, ``p (2, ...)``."""
    point, theta, dist, reach = nearest_arm3(*arm_arrays, b, t0, p, r, tol, dtol, compact)
    return reach if reachable_only else NearestResult(point, theta, dist, reach)


def _solve_flat(arm_arrays, flat, dtol, tol, reachable_only, compact=True):
    """The solver on flat target-major arrays ``flat = (blocked, theta0, target, ref)`` of
    shapes ``(size, J), (size, J), (size, 2), (size, J)`` (rad, rad, m, rad): outputs with
    leading axis ``size``. Element-wise per target, so a split of the rows into whole blocks
    of ``BLOCK`` gives the same numbers. ``compact``: see :func:`nearest_arm3`."""
    n = arm_arrays[0].shape[0]
    if n != 3:  # the generic enumeration, one target per vmap lane
        out = jax.vmap(lambda b, t0, p, r: nearest_enumerated(*arm_arrays, b, t0, p, r, tol, dtol))(*flat)
        return out.reachable if reachable_only else out
    # 3 joints: element-wise over the targets, laid out joint-major (the batch innermost)
    size = flat[0].shape[0]
    cols = [jnp.moveaxis(a, 0, -1) for a in flat]  # (k, size)
    if size <= BLOCK:
        out = _solve3(arm_arrays, *cols, tol, dtol, reachable_only, compact)
    else:  # blocks of BLOCK targets in a loop: the working set of one block fits the cache
        n_blocks = -(-size // BLOCK)
        pad = n_blocks * BLOCK - size
        cols = [jnp.pad(c, ((0, 0), (0, pad)), mode="edge").reshape(c.shape[0], n_blocks, BLOCK).swapaxes(0, 1) for c in cols]
        out = jax.lax.map(lambda x: _solve3(arm_arrays, *x, tol, dtol, reachable_only, compact), tuple(cols))
        out = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -2).reshape(x.shape[1:-1] + (-1,))[..., :size], out)
    # back to target-major: (size, k)
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -1) if x.ndim == 2 else x, out)


def _flatten(args, batch):
    """``batch + (k,)`` arrays to ``(size, k)``."""
    size = int(np.prod(batch, dtype=np.int64))
    return [a.reshape((size, a.shape[-1])) for a in args]


def _unflatten(out, batch):
    """Outputs with leading axis ``size`` back to ``batch + (...)``."""
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), out)


@functools.partial(jax.jit, static_argnums=(3, 4, 5))
def _batched_jit(arm_arrays, args, dtol, batch, tol, reachable_only):
    if batch == () and arm_arrays[0].shape[0] != 3:  # one target: the enumeration unbatched
        out = nearest_enumerated(*arm_arrays, *args, tol, dtol)
        return out.reachable if reachable_only else out
    return _unflatten(_solve_flat(arm_arrays, _flatten(args, batch), dtol, tol, reachable_only), batch)


# The split over devices pays from 2 blocks of BLOCK targets per device: below that a device's
# share is one block or less, whose time is of the order of the extra dispatch, transfer and
# padding (at most one block per device) the split costs.
SPLIT_BLOCKS = 2
TARGET_AXIS = "target"


# Blocks of BLOCK per device from which a concrete call gathers the fault-free targets apart
# (``arm3_ik.compacted``): faster to run, but that part compiles twice, which a call of a few
# blocks never earns back (docs/performance.md)
COMPACT_BLOCKS = 8


def solve_rows(arm_arrays, flat, dtol, tol, reachable_only, mesh):
    """The solver on flat rows ``flat`` (``_solve_flat``) of a bucket size (``bucket_rows``),
    split over ``mesh`` (``shard_map``) when it is not None: each device solves whole blocks
    of BLOCK, as the one-device path does, so the numbers are the same, bitwise. One jitted
    program per ``(tol, reachable_only, mesh, compact)`` (compact from ``COMPACT_BLOCKS``),
    saved between processes (``jaxfdi.compilecache``)."""
    compact = compacts(flat[0].shape[0], 1 if mesh is None else mesh.devices.size)
    return rows_program(float(tol), bool(reachable_only), mesh, compact)(arm_arrays, flat, dtol)


def compacts(rows: int, n_devices: int = 1) -> bool:
    """Whether a concrete call solved on ``rows`` rows split over ``n_devices`` gathers its
    fault-free targets apart: from ``COMPACT_BLOCKS`` blocks of ``BLOCK`` per device."""
    return rows // n_devices >= COMPACT_BLOCKS * BLOCK


@functools.cache
def rows_program(tol: float, reachable_only: bool, mesh, compact: bool) -> SavedProgram:
    """``solve_rows``'s jitted program for ``(tol, reachable_only, mesh, compact)``,
    arguments ``(arm_arrays, flat, dtol)``."""

    def solve_rows(arm_arrays, flat, dtol):
        if mesh is None:
            return _solve_flat(arm_arrays, flat, dtol, tol, reachable_only, compact)
        rows, rep = PartitionSpec(TARGET_AXIS), PartitionSpec()
        local = lambda arrays, d, *f: _solve_flat(arrays, f, d, tol, reachable_only, compact)  # noqa: E731
        return jax.shard_map(local, mesh=mesh, in_specs=(rep, rep) + (rows,) * len(flat), out_specs=rows, check_vma=False)(arm_arrays, dtol, *flat)

    return SavedProgram(solve_rows, f"reach.solve_rows{(tol, reachable_only, compact)}", mesh)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _padded(args, batch, rows):
    """``args = (blocked, theta0, target, ref)`` (``batch + (k,)``) flattened to ``(rows, k)``:
    the last row repeated with every joint blocked, the cheapest query (the tip is fixed), which
    leaves the fault-free targets of a block as few as they were (``arm3_ik.compacted``)."""
    flat = _flatten(args, batch)
    widths = ((0, rows - flat[0].shape[0]), (0, 0))
    return [jnp.pad(flat[0], widths, constant_values=True)] + [jnp.pad(a, widths, mode="edge") for a in flat[1:]]


@functools.partial(jax.jit, static_argnums=(1,))
def _unpadded(out, batch):
    """The solver's outputs on padded rows back to ``batch + (...)``."""
    size = int(np.prod(batch, dtype=np.int64))
    return _unflatten(jax.tree_util.tree_map(lambda x: x[:size], out), batch)


def bucket_rows(size: int, n_devices: int = 1) -> int:
    """Rows a concrete call of ``size`` targets is solved on: ``SMALL_ROWS`` for a small batch
    on one device, else whole blocks of ``BLOCK`` per device, their number rounded up to one of
    16 steps per octave (at most 1/16 more rows).

    The solver's program is compiled per row count, so every batch of up to ``SMALL_ROWS``
    targets shares one program, every batch of up to ``BLOCK`` per device another, and a new
    batch size rarely compiles a new one; the padding costs at most one block per device below
    16 blocks, at most 6 % of the rows above. The small program is about half the compile of a
    block's: its blocks are below ``COMPACT_MIN``, where the fault-free targets are not gathered
    apart (``arm3_ik.compacted``)."""
    if n_devices == 1 and size <= SMALL_ROWS:
        return SMALL_ROWS
    blocks = max(1, -(-size // (n_devices * BLOCK)))
    step = 1 << max(0, blocks.bit_length() - 5)
    return -(-blocks // step) * step * BLOCK * n_devices


@functools.cache
def _target_mesh(devices: tuple) -> Mesh:
    return Mesh(np.asarray(devices), (TARGET_AXIS,))


def split_devices(size: int, devices: tuple | None = None) -> tuple:
    """The devices (default: the local ones) to split ``size`` targets over: all of them when
    there are several and each gets at least ``SPLIT_BLOCKS`` blocks of ``BLOCK`` targets,
    else ``()`` (one device). Starts JAX's backend: call after :func:`jaxfdi.cores.use_all_cores`."""
    devices = tuple(jax.local_devices()) if devices is None else tuple(devices)
    return devices if len(devices) > 1 and size >= SPLIT_BLOCKS * BLOCK * len(devices) else ()


def _batched(arm_arrays, args, batch, tol, dtol, reachable_only=False, concrete=False):
    size = int(np.prod(batch, dtype=np.int64))
    if not concrete or size == 0 or (batch == () and arm_arrays[0].shape[0] != 3):
        # jit here so eager calls do not dispatch hundreds of tiny ops; nested in a user's jit
        # this is inlined (the user's program decides the shapes and the devices)
        return _batched_jit(arm_arrays, args, dtol, tuple(batch), float(tol), bool(reachable_only))
    devices = split_devices(size)
    mesh = _target_mesh(devices) if devices else None
    flat = _padded(args, tuple(batch), bucket_rows(size, len(devices) or 1))
    if mesh is not None:
        # inputs on one device (committed, e.g. a jit's output) would clash with the mesh
        arm_arrays, flat, dtol = jax.device_put((arm_arrays, flat, dtol), NamedSharding(mesh, PartitionSpec()))
    return _unpadded(solve_rows(arm_arrays, flat, dtol, float(tol), bool(reachable_only), mesh), tuple(batch))


def all_cores(arm: Arm, lock: Lock, target, current=None) -> bool:
    """Whether a call on these inputs may use every core: True when they are concrete (not
    under a user's trace), after applying :func:`jaxfdi.cores.use_all_cores` (call it before
    any JAX work); False under a trace, where nothing changes."""
    values = (arm.lengths, arm.lower, arm.upper, lock.mask, lock.theta0, target) + (() if current is None else (current,))
    if not is_concrete(*values):
        return False
    use_all_cores()
    return True


def is_reachable(arm: Arm, lock: Lock, target: jax.Array) -> jax.Array:
    """Whether the tip can reach ``target`` with ``lock``'s joints blocked: exact, not sampled.

    Args:
      arm:    the arm (1 to 3 joints).
      lock:   blocked joints ``mask (..., J)`` and their angles ``theta0 (..., J)`` in rad;
              may be traced (the case is selected with ``where``, never a Python branch).
      target: (..., 2) tip target in m.
    Returns:
      (...,) bool. Points within rounding headroom (about 1e-10 m in float64, 5e-5 m in
      float32) of the border count as reachable.

    Called with concrete inputs it uses every core as :func:`nearest_reachable` does.
    """
    concrete = all_cores(arm, lock, target)
    arm_arrays, args, batch, tol, dtol = prepare_query(arm, lock, target, None)
    # nearest_reachable's solver, compiled for the flag alone (no selection of the angles)
    return _batched(arm_arrays, args, batch, tol, dtol, reachable_only=True, concrete=concrete)


def nearest_reachable(arm: Arm, lock: Lock, target: jax.Array, current: jax.Array | None = None) -> NearestResult:
    """The globally nearest reachable tip point and the joint angles reaching it (closed form).

    For a reachable target: the IK solution of the free joints nearest to ``current`` (least
    squared joint motion; exact with one or two free joints, the best of the closed-form
    sweep samples of joint 1 in the redundant fault-free case). Otherwise the optimum is
    one of the closed-form stationary configurations (free joints at a limit, or inside and
    aligned with the tip-target line); all are evaluated, the feasible nearest kept, ties
    broken by least motion from ``current``. No iterations.

    Args:
      arm:     the arm (1 to 3 joints).
      lock:    ``mask (..., J)``, ``theta0 (..., J)`` in rad; may be traced.
      target:  (..., 2) in m.
      current: optional (..., J) present joint angles in rad (default: the middle of the limits).
    Returns:
      :class:`NearestResult` with ``point (..., 2)``, ``theta (..., J)``, ``distance (...)``,
      ``reachable (...)``, broadcast over the leading axes of the inputs.

    Called with concrete inputs (not under a trace) it applies
    :func:`jaxfdi.cores.use_all_cores` first (``JAXFDI_CPU=keep`` opts out) and, with several
    local devices and at least ``SPLIT_BLOCKS * BLOCK`` targets per device, splits the targets
    over the devices: the same numbers, bitwise, and results sharded like ``simulate``'s.
    The targets are then padded to a bucket size (:func:`bucket_rows`): every batch of up to
    ``SMALL_ROWS`` targets runs one compiled program, every batch of up to ``BLOCK`` per device
    another, a new batch size rarely compiles again, and a target's answer does not depend on
    the batch it came in (bitwise within a bucket; across buckets, other programs, to rounding).
    """
    concrete = all_cores(arm, lock, target, current)
    arm_arrays, args, batch, tol, dtol = prepare_query(arm, lock, target, current)
    return _batched(arm_arrays, args, batch, tol, dtol, concrete=concrete)


def chunk_rows(size: int) -> int:
    """Rows per call of the chunked versions: ``size`` per local device (after
    :func:`jaxfdi.cores.use_all_cores`), so each call's split gives every device ``size`` rows."""
    use_all_cores()
    return max(1, int(size)) * jax.local_device_count()


def nearest_chunked(arm, mask, theta0, points, current=None, size: int = 4096, *, progress: Progress | None = None):
    """``nearest_reachable`` row by row in blocks of ``size`` rows per local device: one
    compiled shape for any number of rows (``is_reachable`` is the same compiled function).
    Uses every core as ``nearest_reachable`` does (``JAXFDI_CPU=keep`` opts out).

    Args: mask (M, J) bool, theta0 (M, J) rad, points (M, 2) m, current (M, J) rad or None
    (the middle of the limits); ``progress`` an optional ``(done, total, info)`` callback.
    Returns numpy ``theta (M, J)``, ``reachable (M,)``, ``distance (M,)``."""
    rows = chunk_rows(size)  # before any JAX work
    M, J = len(points), np.shape(mask)[-1]
    if current is None:
        current = np.broadcast_to(0.5 * (np.asarray(arm.lower) + np.asarray(arm.upper)), (M, J))
    dt = np.float64 if jax.config.jax_enable_x64 else np.float32
    args = (np.asarray(mask, bool), np.asarray(theta0, dt), np.asarray(points, dt), np.asarray(current, dt))
    r = map_chunks(lambda a: nearest_reachable(arm, Lock(a[0], a[1]), a[2], a[3]), args, rows, progress=progress)
    return r.theta, r.reachable, r.distance


def reachable_chunked(arm, mask, theta0, points):
    """Exact reachability of ``points (M, 2)`` for locks ``mask, theta0 (M, J)``: (M,) bool
    (:func:`is_reachable` in blocks of 4096 rows per local device)."""
    rows = chunk_rows(4096)
    dt = np.float64 if jax.config.jax_enable_x64 else np.float32
    args = (np.asarray(mask, bool), np.asarray(theta0, dt), np.asarray(points, dt))
    return map_chunks(lambda a: is_reachable(arm, Lock(a[0], a[1]), a[2]), args, rows)
