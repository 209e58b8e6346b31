"""Reproduces the kinematic figures of the paper (section 4) with the exact zone machinery.

    python experiments/paper_figures.py --out experiments/figures

- fig4_zones.png: zones 0, I, II, III with the blocked joint at 0 degrees (fig. 4 left).
- fig4_zone1_movement.png: zone I as theta_1 is blocked from 0 to 90 degrees (fig. 4).
- fig5_theta3_blocked.png: work areas of joint 3 and of the tip with theta_3 blocked at 0
  and at 90 degrees, and the two-stage motion of fig. 5 (I -> 1 with theta_1, theta_2, then
  1 -> 2 with delta theta_2 alone, both points in zone III and in zone I for the fixed theta_1).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import matplotlib

jax.config.update("jax_enable_x64", True)  # exact borders to 1e-6 m in the plots
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxfdi import Arm, Lock, forward_kinematics, is_reachable, joint_positions, nearest_reachable  # noqa: E402
from jaxfdi.viz.zones import plot_zone  # noqa: E402

ARM = Arm()
EXTENT = (-1.55, 2.55, -0.35, 2.55)
DEG = np.pi / 180


def zone_panel(ax, lock, color, title, zone0=True):
    if zone0:
        plot_zone(ARM, Lock.free(), ax=ax, color="0.55", fill=False, extent=EXTENT, label="zone 0 border")
    plot_zone(ARM, lock, ax=ax, color=color, extent=EXTENT, label=title)
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)


def fig4_zones(out: Path):
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), constrained_layout=True)
    zone_panel(axes[0, 0], Lock.free(), "tab:gray", "zone 0: no fault", zone0=False)
    zone_panel(axes[0, 1], Lock.from_joints({1: 0.0}), "tab:blue", "zone I: J1 blocked at 0°")
    zone_panel(axes[1, 0], Lock.from_joints({2: 0.0}), "tab:green", "zone II: J2 blocked at 0°")
    zone_panel(axes[1, 1], Lock.from_joints({3: 0.0}), "tab:red", "zone III: J3 blocked at 0°")
    fig.suptitle("Fault zones of the tip (l = 1.0, 0.8, 0.6 m; joints in [0°, 90°]); shaded: reachable (exact)")
    fig.savefig(out / "fig4_zones.png", dpi=110)
    plt.close(fig)


def fig4_movement(out: Path):
    fig, ax = plt.subplots(figsize=(8, 7), constrained_layout=True)
    plot_zone(ARM, Lock.free(), ax=ax, color="0.6", fill=True, extent=EXTENT, label="zone 0")
    cmap = plt.get_cmap("viridis")
    angles = [0, 15, 30, 45, 60, 75, 90]
    for k, a in enumerate(angles):
        plot_zone(ARM, Lock.from_joints({1: a * DEG}), ax=ax, color=cmap(k / (len(angles) - 1)), fill=False, extent=EXTENT, label=f"zone I, θ1 = {a}°")
    ax.legend(loc="lower left", fontsize=8, ncol=2)
    ax.set_title("Movement of zone I for θ1 from 0° to 90° (borders)")
    fig.savefig(out / "fig4_zone1_movement.png", dpi=110)
    plt.close(fig)


def draw_arm(ax, theta, color, label=None, alpha=1.0):
    pts = np.asarray(joint_positions(ARM, np.asarray(theta)))
    ax.plot(pts[:, 0], pts[:, 1], "-o", color=color, lw=2.5, ms=4, alpha=alpha, label=label)


def fig5(out: Path):
    arm12 = Arm(lengths=(1.0, 0.8), lower=(0.0, 0.0), upper=(np.pi / 2, np.pi / 2))
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.3), constrained_layout=True)
    for ax, t3 in zip(axes, (0.0, 90.0)):
        plot_zone(arm12, Lock.free(2), ax=ax, color="tab:orange", extent=EXTENT, label="work area of J3")
        plot_zone(ARM, Lock.from_joints({3: t3 * DEG}), ax=ax, color="tab:red", extent=EXTENT, label=f"work area of T (zone III, θ3 = {t3:.0f}°)")
        ax.set_title(f"θ3 blocked at {t3:.0f}°")
    # two-stage motion of fig. 5 with theta_3 blocked at 0
    ax = axes[0]
    lock = Lock.from_joints({3: 0.0})
    theta_i = np.array([5 * DEG, 80 * DEG, 0.0])
    p_i = np.asarray(forward_kinematics(ARM, theta_i))
    target1 = np.asarray(forward_kinematics(ARM, np.array([20 * DEG, 40 * DEG, 0.0])))
    r1 = nearest_reachable(ARM, lock, target1, current=theta_i)
    assert bool(r1.reachable)
    theta_1 = np.asarray(r1.theta)
    theta_2 = theta_1 + np.array([0.0, -35 * DEG, 0.0])  # delta theta_2 alone
    theta_2[1] = np.clip(theta_2[1], 0.0, np.pi / 2)
    p_1, p_2 = np.asarray(forward_kinematics(ARM, theta_1)), np.asarray(forward_kinematics(ARM, theta_2))
    # point 2 is in zone III (theta_3 = 0) and in zone I for theta_1 fixed at its last command
    both = is_reachable(ARM, Lock.from_joints({1: float(theta_1[0]), 3: 0.0}), np.stack([p_1, p_2]))
    assert bool(np.all(np.asarray(both)))
    plot_zone(
        ARM, Lock.from_joints({1: float(theta_1[0])}), ax=ax, color="tab:blue", fill=False, extent=EXTENT, label=f"zone I, θ1 fixed at {theta_1[0] / DEG:.1f}°"
    )
    s = np.linspace(0, 1, 60)[:, None]
    path1 = np.asarray(forward_kinematics(ARM, theta_i + s * (theta_1 - theta_i)))
    path2 = np.asarray(forward_kinematics(ARM, theta_1 + s * (theta_2 - theta_1)))
    ax.plot(path1[:, 0], path1[:, 1], "k--", lw=1.8, label="I → 1: θ1 and θ2")
    ax.plot(path2[:, 0], path2[:, 1], "k:", lw=2.4, label="1 → 2: Δθ2 only")
    draw_arm(ax, theta_i, "0.35", alpha=0.6)
    draw_arm(ax, theta_1, "0.15")
    draw_arm(ax, theta_2, "tab:purple")
    for name, p in (("I", p_i), ("1", p_1), ("2", p_2)):
        ax.annotate(name, p, xytext=(6, 6), textcoords="offset points", fontsize=13, weight="bold")
    for a in axes:
        a.legend(loc="upper right", fontsize=8)
    fig.suptitle("Work areas of joint 3 and of the tip with θ3 blocked (fig. 5), and the two-stage motion")
    fig.savefig(out / "fig5_theta3_blocked.png", dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "figures"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig4_zones(out)
    fig4_movement(out)
    fig5(out)
    for p in sorted(out.glob("*.png")):
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
