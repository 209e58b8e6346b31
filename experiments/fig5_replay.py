"""The paper's fig. 5 situation as a simulated run: theta_3 blocked at 0 deg.

The paper moves the tip from the initial point I to point 1 with theta_1 and theta_2, then
from point 1 to point 2 with delta theta_2 alone (sequential single-joint plan). The
supervisor of jaxfdi instead re-plans both healthy joints at once to the IK solution nearest
the current configuration (simultaneous plan). Both run on the same simulated servos (PI,
5 % mismatch off, encoder noise on) with the same mean joint speed; we measure the control
time (until the tip stays within 1 mm of point 2) and the joint motion, to check the paper's
claim of a "diminution of the control times".

    python experiments/fig5_replay.py [--out experiments/results/fig5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import jaxfdi
import jaxfdi.io
from jaxfdi.viz.figures import new_figure, save_figure

ARM = jaxfdi.Arm()
SPEED = 1.0  # rad/s mean joint speed of every planned move (the same for both plans)
DT = 1e-3


def move(start, goal, *, t0=0.0, steps=3000, seed=0):
    """One minimum-jerk move of the simulated arm with joint 3 blocked from t = 0."""
    duration = max(0.25, float(np.max(np.abs(np.subtract(goal, start)))) / SPEED)
    sc = jaxfdi.make_scenarios(start, goal, move_start=t0, move_duration=duration, fault=[0, 0, 1], onset=0.0, encoder_noise=2e-4, seed=seed)
    m, tr = jaxfdi.simulate(sc, n_steps=steps, record=True, dtype=jnp.float64)
    return m, tr, duration


def settle_time(tip, target, t, tol=1e-3):
    """First time after which the tip stays within ``tol`` m of ``target``."""
    err = np.linalg.norm(tip - target, axis=-1)
    outside = np.nonzero(err > tol)[0]
    return float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < len(t) else (0.0 if not outside.size else np.inf)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "fig5")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)

    initial = np.radians([10.0, 80.0, 0.0])
    point1_q = np.radians([60.0, 30.0, 0.0])  # reached with theta_1 and theta_2
    point2_q = np.radians([60.0, 75.0, 0.0])  # then delta theta_2 alone
    point1 = np.asarray(jaxfdi.forward_kinematics(ARM, point1_q))
    point2 = np.asarray(jaxfdi.forward_kinematics(ARM, point2_q))
    lock = jaxfdi.Lock.from_joints({3: 0.0})
    assert bool(jaxfdi.is_reachable(ARM, lock, point2)), "point 2 must lie in zone III"

    # sequential (paper): I -> 1 with theta_1, theta_2, then 1 -> 2 with delta theta_2
    m1, tr1, d1 = move(initial, point1_q, steps=int((0.1 + 1.0 / SPEED * 2 + 0.6) / DT), seed=1)
    t_stage1 = settle_time(np.asarray(tr1.tip), point1, np.asarray(tr1.t))
    start2 = np.asarray(m1.final_theta)
    m2, tr2, d2 = move(start2, point2_q, steps=3000, seed=2)
    t_stage2 = settle_time(np.asarray(tr2.tip), point2, np.asarray(tr2.t))
    seq_time = t_stage1 + t_stage2
    seq_motion = float(np.sum(np.asarray(m1.joint_motion)) + np.sum(np.asarray(m2.joint_motion)))

    # simultaneous (supervisor): the IK solution for point 2 nearest the initial configuration
    best = jaxfdi.nearest_reachable(ARM, lock, point2, initial)
    ms, trs, ds = move(initial, np.asarray(best.theta), steps=4000, seed=3)
    sim_time = settle_time(np.asarray(trs.tip), point2, np.asarray(trs.t))
    sim_motion = float(np.sum(np.asarray(ms.joint_motion)))

    result = dict(
        speed_rad_s=SPEED,
        initial_deg=np.degrees(initial).tolist(),
        point1_m=point1.tolist(),
        point2_m=point2.tolist(),
        sequential=dict(
            control_time_s=seq_time, stage1_s=t_stage1, stage2_s=t_stage2, joint_motion_rad=seq_motion, final_error_mm=float(m2.final_tip_error) * 1e3
        ),
        simultaneous=dict(
            control_time_s=sim_time,
            joint_motion_rad=sim_motion,
            goal_deg=np.degrees(np.asarray(best.theta)).tolist(),
            final_error_mm=float(ms.final_tip_error) * 1e3,
        ),
        control_time_reduction=1 - sim_time / seq_time,
        motion_reduction=1 - sim_motion / seq_motion,
    )
    args.out.mkdir(parents=True, exist_ok=True)
    jaxfdi.io.save_json(args.out / "fig5_replay.json", result)

    fig, (ax, bx) = new_figure(1, 2, figsize=(11, 4.6))
    pts, on, _ = jaxfdi.border_samples(ARM, lock, n_samples=129)
    pts, on = np.asarray(pts), np.asarray(on)
    for a in range(pts.shape[0]):
        ax.plot(*np.where(on[a][:, None], pts[a], np.nan).T, color="0.6", lw=1)
    ax.plot(*np.asarray(tr1.tip).T, color="tab:orange", lw=1.5, label="sequential: I -> 1 (theta1, theta2)")
    ax.plot(*np.asarray(tr2.tip).T, color="tab:red", lw=1.5, label="sequential: 1 -> 2 (delta theta2)")
    ax.plot(*np.asarray(trs.tip).T, color="tab:blue", lw=1.5, label="simultaneous re-plan")
    for name, p in (("I", np.asarray(jaxfdi.forward_kinematics(ARM, initial))), ("1", point1), ("2", point2)):
        ax.plot(*p, "ko", ms=4)
        ax.annotate(name, p, textcoords="offset points", xytext=(5, 5))
    ax.set_aspect("equal")
    ax.set_title("theta3 blocked at 0 deg: zone III border (grey)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7, loc="lower left")
    t_seq = np.concatenate([np.asarray(tr1.t)[: int(t_stage1 / DT)], t_stage1 + np.asarray(tr2.t)])
    e_seq = np.concatenate([np.linalg.norm(np.asarray(tr1.tip)[: int(t_stage1 / DT)] - point2, axis=-1), np.linalg.norm(np.asarray(tr2.tip) - point2, axis=-1)])
    bx.semilogy(t_seq, e_seq, color="tab:red", label=f"sequential: {seq_time:.2f} s, {seq_motion:.2f} rad")
    bx.semilogy(
        np.asarray(trs.t),
        np.linalg.norm(np.asarray(trs.tip) - point2, axis=-1),
        color="tab:blue",
        label=f"simultaneous: {sim_time:.2f} s, {sim_motion:.2f} rad",
    )
    bx.axhline(1e-3, color="0.5", ls="--", lw=0.8)
    bx.set_xlabel("time (s)")
    bx.set_ylabel("distance of the tip to point 2 (m)")
    bx.set_title("control time until within 1 mm")
    bx.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, args.out / "fig5_replay.png")
    print(f"sequential (paper): control time {seq_time:.3f} s ({t_stage1:.3f} + {t_stage2:.3f}), joint motion {seq_motion:.3f} rad")
    print(f"simultaneous re-plan: control time {sim_time:.3f} s, joint motion {sim_motion:.3f} rad")
    print(
        f"control time {100 * result['control_time_reduction']:.0f} % shorter, joint motion {100 * result['motion_reduction']:.0f} % less; written {args.out}"
    )


if __name__ == "__main__":
    main()
