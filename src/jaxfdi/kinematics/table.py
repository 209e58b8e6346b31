"""The paper's step 1 as a stored table, beside the exact on-demand solver.

Ivanescu et al. keep "a database in the memory of the robot control computer with the border of
the robot fault zones" and claim shorter control times and less memory from it. Here that
database is a lookup table: for each joint that can block alone (zones I, II, III), a grid of
blocking angles, and for each of them a raster of the workspace holding, at every cell's
centre, the exact nearest solution (``nearest_reachable``) and whether the centre is
reachable. A query takes its cell's stored joint angles, puts the blocked joint at its true
angle and refines the free joints by a few damped Gauss-Newton steps towards the target,
clipped to the limits. ``docs/kinematics.md`` has the measured memory, time per re-plan and
answer error against the exact solver (``benchmarks/bench_zone_table.py``).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import check_positive_int
from jaxfdi.batching import Progress
from jaxfdi.core.arm import Arm, forward_kinematics, tip_and_jacobian
from jaxfdi.core.faults import Lock
from jaxfdi.kinematics.geometry import NearestResult
from jaxfdi.kinematics.reach import nearest_chunked, prepare_query

# damping of the Gauss-Newton steps, times the squared reach: keeps a step bounded at a fold
# (a singular configuration) and is far below the curvature elsewhere
DAMPING = 1e-8
MAX_STEP = 0.2  # rad per joint and step: a trust region (the stored start is within a cell)
# a refined query counts as reachable within this many times the exact solver's headroom
# (the steps stop at rounding, a few times eps above the exact answer's)
REACH_HEADROOM = 10.0


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ZoneTable:
    """The stored fault-zone table of one arm (:func:`build_zone_table`).

    Attributes:
      angles: (J, G) blocking angles of the grid in rad, per joint ``k`` (row ``k`` is zone
        ``k + 1``: joint ``k`` blocked alone), evenly spaced over its limits.
      origin: (2,) m, the lower left corner of the raster (the workspace's bounding box).
      cell:   (2,) m, the raster's cell size in x and y.
      theta:  (J, G, N, N, J) rad, the exact nearest solution at each cell centre
        ``[k, g, iy, ix]`` (``current`` the middle of the limits).
      reach:  (J, G, N, N) bool, that centre is reachable.
    """

    angles: jax.Array
    origin: jax.Array
    cell: jax.Array
    theta: jax.Array
    reach: jax.Array

    @property
    def nbytes(self) -> int:
        """Bytes the table holds in memory."""
        return int(sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(self)))


def workspace_box(arm: Arm, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box ``(lo (2,), hi (2,))`` in m of the fault-free workspace: the extremes of
    the tip over an ``n``-point grid per joint of the limits, widened by ``2 reach / n``
    (the most a grid step of the last joint moves the tip)."""
    axes = [np.linspace(a, b, n) for a, b in zip(np.asarray(arm.lower), np.asarray(arm.upper))]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, arm.n_joints)
    tip = np.asarray(forward_kinematics(arm, grid), float)
    margin = 2 * arm.reach / n
    return tip.min(0) - margin, tip.max(0) + margin


def build_zone_table(arm: Arm, n_angles: int = 91, n_cells: int = 128, *, dtype=np.float32, progress: Progress | None = None) -> ZoneTable:
    """The stored table of zones I..J for ``arm``: ``n_angles`` blocking angles per joint and
    ``n_cells`` x ``n_cells`` cells over the workspace's bounding box, filled by the exact
    solver (``J * n_angles * n_cells**2`` nearest points; 4.5e6 for the defaults).

    Args:
      arm: the arm (its joints must be able to move: ``lower < upper``).
      n_angles: blocking angles per joint, >= 2 (91: every degree of a 90-degree range).
      n_cells: cells per side of the raster.
      dtype: of the stored angles (float32 halves the memory of float64).
      progress: optional ``(done, total, info)`` callback over the exact solves.
    Returns:
      :class:`ZoneTable` (``nbytes`` says its size).
    """
    n_angles = check_positive_int("n_angles", n_angles)
    n_cells = check_positive_int("n_cells", n_cells)
    if n_angles < 2:
        raise ValueError(f"n_angles must be at least 2 (the grid spans each joint's limits), got {n_angles}")
    lo, hi = np.asarray(arm.lower, float), np.asarray(arm.upper, float)
    if np.any(hi <= lo):
        j = int(np.argmax(hi <= lo))
        raise ValueError(f"build_zone_table: joint {j + 1} cannot move (lower {lo[j]:.6g} >= upper {hi[j]:.6g} rad), so it has no zone of its own")
    J = arm.n_joints
    angles = np.linspace(lo, hi, n_angles).T  # (J, G)
    box_lo, box_hi = workspace_box(arm)
    cell = (box_hi - box_lo) / n_cells
    centres = box_lo + cell * (np.stack(np.meshgrid(np.arange(n_cells), np.arange(n_cells), indexing="xy"), -1) + 0.5)  # (N, N, 2): [iy, ix]
    k, g = np.meshgrid(np.arange(J), np.arange(n_angles), indexing="ij")  # (J, G)
    mask = np.broadcast_to(np.eye(J, dtype=bool)[k][:, :, None, None, :], (J, n_angles, n_cells, n_cells, J))
    theta0 = np.where(mask, angles[k, g][..., None, None, None], 0.5 * (lo + hi))
    points = np.broadcast_to(centres, (J, n_angles, n_cells, n_cells, 2))
    rows = lambda x: x.reshape(-1, x.shape[-1])  # noqa: E731
    theta, reach, _ = nearest_chunked(arm, rows(mask), rows(theta0), rows(points), progress=progress)
    shape = (J, n_angles, n_cells, n_cells)
    return ZoneTable(
        angles=np.asarray(angles, dtype),
        origin=np.asarray(box_lo, dtype),
        cell=np.asarray(cell, dtype),
        theta=np.asarray(theta, dtype).reshape(shape + (J,)),
        reach=np.asarray(reach, bool).reshape(shape),
    )


def check_zone_table(name: str, table, arm: Arm) -> None:
    """``table`` is a :class:`ZoneTable` whose shapes fit ``arm`` (``ValueError`` naming
    ``name`` otherwise)."""
    if not isinstance(table, ZoneTable):
        raise ValueError(f"{name} must be a ZoneTable (jaxfdi.kinematics.build_zone_table), got {type(table).__name__}")
    J = arm.n_joints
    shapes = [np.shape(x) for x in (table.angles, table.origin, table.cell, table.theta, table.reach)]
    G = shapes[0][-1] if len(shapes[0]) == 2 else 0
    N = shapes[4][-1] if len(shapes[4]) == 4 else 0
    if shapes != [(J, G), (2,), (2,), (J, G, N, N, J), (J, G, N, N)] or G < 2 or N < 1:
        raise ValueError(f"{name} does not fit this arm of {J} joints (shapes {shapes}); build it with build_zone_table(arm)")


def table_nearest(table: ZoneTable, arm: Arm, lock: Lock, target: jax.Array, *, refine: int = 6) -> tuple[NearestResult, jax.Array]:
    """The nearest reachable point from the stored table, for locks with one blocked joint.

    The blocking angle is rounded to the table's grid and the target to its cell; the cell's
    stored solution, with the blocked joint at its true angle, is refined by ``refine`` damped
    Gauss-Newton steps of the free joints (clipped to the limits). With ``refine = 0`` the
    answer is the stored one and ``reachable`` the cell centre's flag; otherwise ``reachable``
    is the refined tip within rounding headroom of the target.

    Args:
      table: from :func:`build_zone_table` for this ``arm``.
      arm: the arm.
      lock: ``mask (..., J)``, ``theta0 (..., J)`` rad; may be traced.
      target: (..., 2) m.
      refine: static, number of refinement steps (>= 0).
    Returns:
      ``(NearestResult, covered)``: the result as ``nearest_reachable``'s, and ``covered
      (...)`` bool, the lock has exactly one blocked joint (other locks are not in the table:
      their rows hold the stored answer of joint 1's zone and must be answered otherwise).
    """
    if isinstance(refine, bool) or not isinstance(refine, (int, np.integer)) or refine < 0:
        raise ValueError(f"refine must be an integer >= 0, got {refine!r}")
    check_zone_table("table", table, arm)
    arm_arrays, (blocked, theta0, target, _), batch, _, dtol = prepare_query(arm, lock, target, None)
    flat = [x.reshape((-1,) + x.shape[len(batch) :]) for x in (blocked, theta0, target)]
    res, covered = _lookup_jit(table, arm_arrays, *flat, dtol * REACH_HEADROOM, int(refine))
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), (res, covered))


@functools.partial(jax.jit, static_argnums=(6,))
def _lookup_jit(table, arm_arrays, blocked, theta0, target, tol, refine):
    one = functools.partial(_lookup_one, table, arm_arrays, tol=tol, refine=refine)
    return jax.vmap(one)(blocked, theta0, target)


def _lookup_one(table: ZoneTable, arm_arrays: tuple, blocked, theta0, target, *, tol, refine: int) -> tuple[NearestResult, jax.Array]:
    """One query of :func:`table_nearest`, unbatched: ``arm_arrays = (lengths, lo, hi)`` (J,)
    m and rad, ``blocked, theta0 (J,)``, ``target (2,)`` m, ``tol`` m the reachability
    headroom."""
    lengths, lo, hi = arm_arrays
    dt = target.dtype
    angles, origin, cell = (jnp.asarray(x, dt) for x in (table.angles, table.origin, table.cell))
    G, N = angles.shape[1], table.reach.shape[-1]
    covered = jnp.sum(blocked) == 1
    k = jnp.argmax(blocked)
    step = angles[k, 1] - angles[k, 0]
    g = jnp.clip(jnp.round((theta0[k] - angles[k, 0]) / step), 0, G - 1).astype(jnp.int32)
    ix, iy = (jnp.clip(jnp.floor((target[i] - origin[i]) / cell[i]), 0, N - 1).astype(jnp.int32) for i in (0, 1))
    theta = jnp.where(blocked, theta0, table.theta[k, g, iy, ix].astype(dt))
    damping = DAMPING * jnp.sum(lengths) ** 2
    traced = Arm(lengths, lo, hi)  # traced arrays: checked on the concrete arm in prepare_query
    point, jac = tip_and_jacobian(traced, theta)
    for _ in range(refine):
        trial = _gauss_newton(jac, theta, point, blocked, target, lo, hi, damping)
        p, j = tip_and_jacobian(traced, trial)
        # kept only where it comes closer: an unreachable target's stored answer is already
        # near its optimum, and a step towards the target would slide along the border
        better = jnp.sum((p - target) ** 2) < jnp.sum((point - target) ** 2)
        theta, point, jac = (jnp.where(better, a, b) for a, b in ((trial, theta), (p, point), (j, jac)))
    distance = jnp.sqrt(jnp.sum((point - target) ** 2))
    reachable = table.reach[k, g, iy, ix] if refine == 0 else distance <= tol
    return NearestResult(point, theta, distance, reachable), covered


def _gauss_newton(jac, theta, tip, blocked, target, lo, hi, damping):
    """One damped least-squares step of the free joints from ``theta`` (tip ``tip``, Jacobian
    ``jac`` (2, J)) towards ``target``, clipped to the limits; the 2 x 2 normal matrix inverted
    in closed form (element-wise, no matrix call)."""
    jx, jy = jac
    jx, jy = jnp.where(blocked, 0.0, jx), jnp.where(blocked, 0.0, jy)
    ex, ey = target[0] - tip[0], target[1] - tip[1]
    damping = damping + ex * ex + ey * ey  # Levenberg-Marquardt: short steps while far off
    a11 = jnp.sum(jx * jx) + damping
    a12 = jnp.sum(jx * jy)
    a22 = jnp.sum(jy * jy) + damping
    det = a11 * a22 - a12 * a12
    w0 = (a22 * ex - a12 * ey) / det
    w1 = (a11 * ey - a12 * ex) / det
    step = jnp.clip(jx * w0 + jy * w1, -MAX_STEP, MAX_STEP)
    return jnp.where(blocked, theta, jnp.clip(theta + step, lo, hi))
