"""``jaxfdi reach`` and ``jaxfdi zones``: the kinematics questions from the command line.

Joints are numbered 1..J as in the paper; angles are in radians unless ``--degrees``;
the default arm has l = (1.0, 0.8, 0.6) m and every joint in [0, pi/2].
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import jax
import numpy as np

from jaxfdi import io
from jaxfdi._validation import check_positive_int
from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import Lock, validate_lock
from jaxfdi.kinematics.reach import nearest_reachable
from jaxfdi.kinematics.zones import STATUS_NAMES, border_arc_indices, border_samples
from jaxfdi.sim.supervisor import CANT_REACH
from jaxfdi.viz.figures import new_figure, save_figure
from jaxfdi.viz.zones import plot_zone


def register(subparsers) -> None:
    reach = subparsers.add_parser(
        "reach",
        help="is a tip target reachable with some joints blocked; the nearest reachable point",
        description="Exact reachability and nearest reachable point of a tip target with blocked joints.",
    )
    reach.add_argument("--target", nargs=2, type=float, required=True, metavar=("X", "Y"), help="tip target in m")
    _arm_args(reach)
    reach.add_argument(
        "--current", nargs="+", type=float, metavar="THETA", help="present joint angles (least joint motion from them); default: middle of the limits"
    )
    reach.add_argument("--json", action="store_true", help="print one JSON object")
    reach.set_defaults(func=_reach)

    zones = subparsers.add_parser(
        "zones",
        help="draw the fault zone (reachable set) of a lock and list its border arcs",
        description="Draws the reachable set of the tip for a lock and lists the border arcs (paper, fig. 4).",
    )
    _arm_args(zones)
    zones.add_argument("--out", default="zones.png", metavar="FILE.png", help="output image (default zones.png)")
    zones.add_argument("--grid", type=int, default=240, metavar="N", help="fill resolution, N x N points (default 240)")
    zones.add_argument("--json", action="store_true", help="print the border arcs as JSON")
    zones.set_defaults(func=_zones)


def _arm_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--lock",
        action="append",
        default=[],
        metavar="JOINT=ANGLE",
        help="block joint JOINT (1-based) at ANGLE, in rad (in degrees with --degrees); repeat for several joints",
    )
    p.add_argument("--lengths", nargs="+", type=float, metavar="L", help="link lengths in m (default 1.0 0.8 0.6)")
    p.add_argument(
        "--limits", nargs="+", type=float, metavar="LO HI", help="joint limits: one LO HI pair for every joint, or one pair per joint (default 0 pi/2)"
    )
    p.add_argument("--degrees", action="store_true", help="angles typed and printed in degrees")


def tidy(obj, digits: int = 12):
    """JSON-ready ``obj`` with floats rounded to ``digits`` significant digits: 30.0, not
    29.999999999999996 (far below any tolerance of the answers)."""
    obj = io.jsonable(obj)
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}")
    if isinstance(obj, dict):
        return {k: tidy(v, digits) for k, v in obj.items()}
    if isinstance(obj, list):
        return [tidy(v, digits) for v in obj]
    return obj


def _setup(args):
    """Arm and lock from the parsed arguments (ValueError on bad input)."""

    jax.config.update("jax_enable_x64", True)  # a one-shot command: full precision is cheap

    scale = math.pi / 180 if args.degrees else 1.0
    lengths = tuple(args.lengths) if args.lengths else (1.0, 0.8, 0.6)
    n = len(lengths)
    if args.limits is None:
        lower, upper = (0.0,) * n, (math.pi / 2,) * n
    else:
        lim = [v * scale for v in args.limits]
        if len(lim) == 2:
            lower, upper = (lim[0],) * n, (lim[1],) * n
        elif len(lim) == 2 * n:
            lower, upper = tuple(lim[0::2]), tuple(lim[1::2])
        else:
            raise ValueError(f"--limits needs 2 or {2 * n} numbers (LO HI per joint), got {len(lim)}")
    arm = Arm(lengths=lengths, lower=lower, upper=upper)
    blocked = {}
    for item in args.lock:
        joint, sep, angle = item.partition("=")
        if not sep:
            raise ValueError(f"--lock must look like JOINT=ANGLE (e.g. 3=0), got {item!r}")
        try:
            j = int(joint)
        except ValueError:
            raise ValueError(f"--lock joint must be an integer in [1, {n}], got {joint!r}") from None
        try:
            a = float(angle) * scale
        except ValueError:
            raise ValueError(f"--lock angle must be a number, got {angle!r}") from None
        if not math.isfinite(a):
            raise ValueError(f"--lock angle must be finite, got {angle!r}")
        if j in blocked:
            raise ValueError(f"--lock joint {j} given twice")
        if not args.degrees and 1 <= j <= n and not lower[j - 1] - 1e-9 <= a <= upper[j - 1] + 1e-9 and lower[j - 1] <= math.radians(a) <= upper[j - 1]:
            raise ValueError(
                f"--lock {item}: {angle} rad is outside joint {j}'s limits, but {angle} degrees is inside: angles are in rad unless you pass --degrees"
            )
        blocked[j] = a
    lock = Lock.from_joints(blocked, n_joints=n)
    return arm, lock, scale


def _reach(args) -> int:

    arm, lock, scale = _setup(args)
    validate_lock(arm, lock)
    target = np.asarray(args.target, float)
    current = None
    if args.current is not None:
        if len(args.current) != arm.n_joints:
            raise ValueError(f"--current needs {arm.n_joints} angles, got {len(args.current)}")
        current = np.asarray(args.current, float) * scale
    res = nearest_reachable(arm, lock, target, current)
    reachable = bool(res.reachable)
    theta = np.asarray(res.theta) / scale
    unit = "deg" if args.degrees else "rad"
    out = {
        "reachable": reachable,
        "alarm": None if reachable else CANT_REACH,
        "target": target.tolist(),
        "point": np.asarray(res.point).tolist(),
        "theta": theta.tolist(),
        "angle_unit": unit,
        "distance": float(res.distance),
        "blocked": {str(i + 1): float(lock.theta0[i] / scale) for i in range(arm.n_joints) if lock.mask[i]},
    }
    if args.json:
        print(json.dumps(tidy(out)))
        return 0
    blocked = ", ".join(f"J{k}={v:.6g} {unit}" for k, v in out["blocked"].items()) or "none"
    print(f"blocked joints: {blocked}")
    print(f"target:    ({target[0]:.6f}, {target[1]:.6f}) m")
    print(f"reachable: {'yes' if reachable else 'no'}")
    if not reachable:
        print(f"CANT_REACH: {CANT_REACH}; going to the nearest reachable point")
    p = out["point"]
    print(f"point:     ({p[0]:.6f}, {p[1]:.6f}) m")
    print("angles:    " + ", ".join(f"theta{i + 1}={t:.6f}" for i, t in enumerate(theta)) + f" {unit}")
    print(f"distance:  {out['distance']:.3e} m")
    return 0


def lock_text(lock, degrees: bool) -> str:
    """``J3 blocked at 0 rad`` (joints numbered from 1), or ``no joint blocked``."""
    mask, theta0 = np.asarray(lock.mask) > 0, np.asarray(lock.theta0)
    unit, f = ("deg", math.degrees) if degrees else ("rad", float)
    parts = [f"J{j + 1} blocked at {f(theta0[j]):.4g} {unit}" for j in np.flatnonzero(mask)]
    return ", ".join(parts) or "no joint blocked"


def zone_figure(arm, lock, grid: int, degrees: bool):
    """The lock's fault zone (red) over zone 0 (grey, no joint blocked), titled and annotated."""
    fig, ax = new_figure(figsize=(6.4, 6.4))
    blocked = bool(np.any(np.asarray(lock.mask) > 0))
    free = Lock.from_joints({}, n_joints=arm.n_joints)
    plot_zone(arm, free, ax=ax, color="0.45", label="zone 0: no joint blocked", grid=grid)
    if blocked:
        plot_zone(arm, lock, ax=ax, color="tab:red", label=f"fault zone: {lock_text(lock, degrees)}", grid=grid)
    ax.set_title(f"Reachable tip positions, {lock_text(lock, degrees)}\n(shaded: reachable; lines: border arcs; triangle: base)", fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    return fig


def _zones(args) -> int:

    arm, lock, scale = _setup(args)
    validate_lock(arm, lock)
    if not str(args.out).lower().endswith(".png"):
        raise ValueError(f"--out must be a .png file, got {args.out!r}")
    if Path(args.out).is_dir():
        raise ValueError(f"--out {args.out} is a folder; give a file name ending in .png")
    io.writable_folder(Path(args.out).resolve().parent, "the folder of --out")
    pts, on, arcs = border_samples(arm, lock, n_samples=65)
    on = np.asarray(on)
    rows = []
    for a in border_arc_indices(arcs, on):
        rows.append(
            {
                "center": np.asarray(arcs.center[a]).tolist(),
                "radius": float(arcs.radius[a]),
                "start": float(arcs.start[a] / scale),
                "span": float(arcs.span[a] / scale),
                "border_fraction": float(on[a].mean()),
                "joints": [STATUS_NAMES[int(s)] for s in np.asarray(arcs.status[a])],
            }
        )

    save_figure(zone_figure(arm, lock, check_positive_int("--grid", args.grid), args.degrees), args.out, dpi=120)
    if args.json:
        print(json.dumps(tidy({"arcs": rows, "angle_unit": "deg" if args.degrees else "rad", "out": str(args.out)})))
        return 0
    unit = "deg" if args.degrees else "rad"
    print(f"{len(rows)} border arcs (centre m, radius m, start/span {unit}, border fraction, joint states):")
    for r in rows:
        c = r["center"]
        print(
            f"  ({c[0]:+.4f}, {c[1]:+.4f})  r={r['radius']:.4f}  start={r['start']:+.4f}  span={r['span']:.4f}  "
            f"{r['border_fraction']:.2f}  " + "; ".join(f"J{i + 1} {s}" for i, s in enumerate(r["joints"]))
        )
    print(f"wrote {args.out}")
    return 0
