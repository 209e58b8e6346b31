"""Kinematic sweeps (no simulation): zone areas over blocked joints and angles, and a map of
targets the supervisor is predicted to reach or to raise the alarm for.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from jaxfdi import io
from jaxfdi.kinematics.areas import grid_area, zone_areas
from jaxfdi.kinematics.reach import nearest_chunked, reachable_chunked
from jaxfdi.sweep.spec import SweepSpec


def run_zone_area(spec: SweepSpec, out, *, plot: Callable | None = None) -> dict:
    """Fault-zone area against the blocking angle of each joint (fig. 4 generalised).

    Writes ``zone_areas.csv``/``.npz`` (joint, angle_rad, angle_deg, area_m2, and the grid
    count ``grid_area_m2`` at a few angles when ``grid_check > 0``) and the plots; returns
    the table."""
    arm, ex = spec.arm, spec.extra
    J = arm.n_joints
    rows_mask, rows_th, joint_col, ang_col = [], [], [], []
    for j in ex["joints"]:
        angles = np.linspace(float(np.asarray(arm.lower)[j - 1]), float(np.asarray(arm.upper)[j - 1]), ex["num"])
        for a in angles:
            m = np.zeros(J, bool)
            m[j - 1] = True
            t = np.zeros(J)
            t[j - 1] = a
            rows_mask.append(m), rows_th.append(t), joint_col.append(j), ang_col.append(a)
    mask, th = np.asarray(rows_mask), np.asarray(rows_th)
    area = zone_areas(arm, mask, th)
    free = float(zone_areas(arm, np.zeros((1, J), bool), np.zeros((1, J)))[0])
    table = dict(joint=np.asarray(joint_col), angle_rad=np.asarray(ang_col), angle_deg=np.degrees(ang_col), area_m2=area, area_fraction_of_zone0=area / free)
    gcheck = np.full(len(area), np.nan)
    if ex["grid_check"]:
        picks = np.unique(np.concatenate([np.flatnonzero(table["joint"] == j)[[0, len(np.flatnonzero(table["joint"] == j)) // 2, -1]] for j in ex["joints"]]))
        gcheck[picks] = grid_area(arm, mask[picks], th[picks], ex["grid_check"])
        free_grid = float(grid_area(arm, np.zeros((1, J), bool), np.zeros((1, J)), ex["grid_check"])[0])
    else:
        free_grid = float("nan")
    table["grid_area_m2"] = gcheck
    out = Path(out)
    io.save_csv(out / "zone_areas.csv", table)
    io.save_npz(out / "zone_areas.npz", zone0_area_m2=free, zone0_grid_area_m2=free_grid, **table)
    files = ["zone_areas.csv", "zone_areas.npz"]
    if plot is not None and spec.outputs["plots"]:
        files += [f.name for f in plot(spec, dict(table=table, zone0_area_m2=free), out)]
    io.save_json(out / "done.json", dict(config_hash=spec.config_hash, files=files, zone0_area_m2=free, zone0_grid_area_m2=free_grid))
    return dict(table=table, zone0_area_m2=free, zone0_grid_area_m2=free_grid, files=files)


def reach_map(spec: SweepSpec):
    """Kinematic prediction over a grid of tip targets for one blocked joint.

    Returns a dict: ``x (R,)``, ``y (R,)`` grid in m; ``category (R, R)`` int: 0 = outside
    zone 0 (no valid target), 1 = reachable with the lock (the supervisor is predicted to
    re-plan the healthy joints and recover), 2 = unreachable (predicted alarm "can't reach
    the final position", the arm goes to the nearest reachable point); ``optimal_error
    (R, R)`` the exact nearest distance in m (the least final error any supervisor can get,
    0 where reachable). A prediction from exact kinematics, not a simulated result.
    """
    arm, ex = spec.arm, spec.extra
    J = arm.n_joints
    R = float(np.sum(np.asarray(arm.lengths)))
    n = ex["resolution"]
    x = np.linspace(-R, R, n)
    y = np.linspace(-R, R, n)
    pts = np.stack(np.meshgrid(x, y, indexing="xy"), -1).reshape(-1, 2)
    m = np.zeros(J, bool)
    m[ex["joint"] - 1] = True
    t = np.zeros(J)
    t[ex["joint"] - 1] = ex["angle"]
    free = reachable_chunked(arm, np.zeros((len(pts), J), bool), np.zeros((len(pts), J)), pts)
    _, reach, dist = nearest_chunked(arm, np.broadcast_to(m, (len(pts), J)), np.broadcast_to(t, (len(pts), J)), pts)
    cat = np.where(~free, 0, np.where(reach, 1, 2))
    dist = np.where(free, dist, np.nan)
    return dict(x=x, y=y, category=cat.reshape(n, n), optimal_error=dist.reshape(n, n), joint=ex["joint"], angle=ex["angle"])


def run_reach_map(spec: SweepSpec, out, *, plot: Callable | None = None) -> dict:
    """Writes ``reach_map``'s grid (npz, csv), the figures (``plot(spec, map, out)``, when
    given and the spec asks for plots) and ``done.json``; returns the map and the counts."""
    m = reach_map(spec)
    out = Path(out)
    io.save_npz(out / "reach_map.npz", **m)
    X, Y = np.meshgrid(m["x"], m["y"], indexing="xy")
    io.save_csv(out / "reach_map.csv", dict(x=X.ravel(), y=Y.ravel(), category=m["category"].ravel(), optimal_error_m=m["optimal_error"].ravel()))
    files = ["reach_map.npz", "reach_map.csv"]
    if plot is not None and spec.outputs["plots"]:
        files += [f.name for f in plot(spec, m, out)]
    counts = {k: int(np.sum(m["category"] == i)) for i, k in enumerate(("outside_zone0", "predicted_recovers", "predicted_alarm"))}
    io.save_json(out / "done.json", dict(config_hash=spec.config_hash, files=files, counts=counts))
    return dict(map=m, counts=counts, files=files)
