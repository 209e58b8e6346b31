"""Diagrams of the README and docs, drawn by the code (matplotlib object API, no pyplot).

    python experiments/diagrams.py [--out docs/figures]

- overview.png: the problem at a glance: a joint blocks during a move, the supervisor re-plans
  the healthy joints inside the fault zone, or raises the alarm (two simulated runs).
- arm.png: the default arm (l = 1.0, 0.8, 0.6 m, joints in [0, pi/2]) in one configuration,
  with the relative joint angles theta_1..theta_3, the link lengths, the base and the tip T.
- fdi_structure.png: the FDI structure of the paper's fig. 2 as jaxfdi implements it: PI
  controller (eq. 2), real joint with the blocking fault (eq. 10-12), encoder, nominal model
  driven by u + x_c1, corrective PI x_c1 (eq. 3-5), detector on x_c1 and supervisor.
- fdi_structure_gripper.png: the same with the gripper position X_g (section 5, fig. 6) as a
  further measured output: the gripper residual r_g = X_g - T(y) joins x_c1 in the detector,
  and the diagnosis names the faulty actuator, encoder or the gripper sensor (core.diagnosis).
- fault_zones.png: zone III (joint 3 blocked at 0 rad) against zone 0 (no joint blocked),
  exact reachable sets, with the arm drawn at one configuration inside zone III.

Float32 is enough for these pictures (a zone grid cell is about 2 cm); it runs in about 20 s on 2 cores.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from matplotlib.patches import Arc, Circle, FancyBboxPatch, Polygon, Rectangle, Wedge

import jaxfdi
from jaxfdi.viz.figures import new_figure, save_figure
from jaxfdi.viz.zones import plot_zone

ARM = jaxfdi.Arm()
THETA = np.array([0.5, 0.75, 0.8])  # rad, the configuration of arm.png
LINK_COLOUR = "#3b5b92"
PLANT_FILL = "#dbe8f6"  # the real loop
FDI_FILL = "#fde6cc"  # the FDI structure (model and corrective control)
DETECT_FILL = "#dff2d8"
SUPER_FILL = "#ececec"
FONT = 11


# --------------------------------------------------------------------------- the arm


def draw_links(ax, pts, colour=LINK_COLOUR, lw=7.0, alpha=1.0, label=None):
    """The links as thick bars, the joints as rings: ``pts`` (J + 1, 2) from ``joint_positions``."""
    ax.plot(pts[:, 0], pts[:, 1], "-", color=colour, lw=lw, solid_capstyle="round", alpha=alpha, zorder=3, label=label)
    for p in pts[:-1]:
        ax.add_patch(Circle(p, 0.045, facecolor="white", edgecolor="k", lw=1.5, zorder=4, alpha=alpha))


def draw_base(ax, size=0.13):
    """A fixed base: a triangle on a hatched ground line at the origin."""
    ax.add_patch(Polygon([(0, 0), (-size, -1.6 * size), (size, -1.6 * size)], closed=True, facecolor="0.75", edgecolor="k", lw=1.2, zorder=2))
    ax.add_patch(Rectangle((-2 * size, -2.1 * size), 4 * size, 0.5 * size, facecolor="none", edgecolor="k", hatch="////", lw=0, zorder=2))
    ax.plot([-2 * size, 2 * size], [-1.6 * size, -1.6 * size], "k-", lw=1.5, zorder=2)


def draw_gripper(ax, tip, phi, size=0.09, colour="k"):
    """Two open jaws at the tip, along the last link's direction ``phi`` (rad)."""
    d = np.array([np.cos(phi), np.sin(phi)])
    n = np.array([-d[1], d[0]])
    palm = tip - 0.3 * size * d
    ax.plot(*np.stack([palm - size * n, palm + size * n]).T, color=colour, lw=2.5, zorder=5)
    for s in (-1, 1):
        root = palm + s * size * n
        ax.plot(*np.stack([root, root + 1.2 * size * d + 0.25 * s * size * n]).T, color=colour, lw=2.5, zorder=5)


def angle_arc(ax, centre, start, span, radius, text, colour, text_radius=None):
    """An arc from direction ``start`` over ``span`` (rad, counter-clockwise) with an arrow head and a label."""
    a0, a1 = np.degrees(start), np.degrees(start + span)
    ax.add_patch(Arc(centre, 2 * radius, 2 * radius, theta1=a0, theta2=a1, color=colour, lw=2, zorder=5))
    end = centre + radius * np.array([np.cos(start + span), np.sin(start + span)])
    tangent = np.array([-np.sin(start + span), np.cos(start + span)])
    ax.annotate("", xy=end, xytext=end - 0.02 * tangent, arrowprops=dict(arrowstyle="-|>", color=colour, lw=2, mutation_scale=14), zorder=5)
    mid = start + 0.5 * span
    r = text_radius if text_radius is not None else radius + 0.12
    ax.text(*(centre + r * np.array([np.cos(mid), np.sin(mid)])), text, color=colour, fontsize=FONT + 3, ha="center", va="center", zorder=6)


def reference_line(ax, start, direction, length):
    """A dashed line from ``start`` along ``direction`` (rad): the direction an angle is measured from."""
    end = start + length * np.array([np.cos(direction), np.sin(direction)])
    ax.plot([start[0], end[0]], [start[1], end[1]], "--", color="0.45", lw=1.2, zorder=2)


def limit_wedges(ax, pts, phi, radius=0.16):
    """The allowed range [lower, upper] of each joint, relative to the previous link, as a faint sector."""
    before = np.concatenate([[0.0], phi[:-1]])  # direction that theta_i is measured from
    for i in range(ARM.n_joints):
        lo, hi = np.degrees(before[i] + ARM.lower[i]), np.degrees(before[i] + ARM.upper[i])
        ax.add_patch(Wedge(pts[i], radius, lo, hi, facecolor="0.85", edgecolor="none", zorder=1))


def arm_figure(out: Path) -> Path:
    pts = np.asarray(jaxfdi.joint_positions(ARM, THETA))
    phi = np.cumsum(THETA)
    fig, ax = new_figure(figsize=(7.2, 6.6))
    limit_wedges(ax, pts, phi)
    # each relative angle is measured from the previous link (the x axis for theta_1)
    reference_line(ax, pts[0], 0.0, 0.75)
    for i in (1, 2):
        reference_line(ax, pts[i], phi[i - 1], 0.5)
    colours = ("tab:red", "tab:green", "tab:purple")
    radii = (0.45, 0.36, 0.32)
    before = np.concatenate([[0.0], phi[:-1]])
    for i in range(3):
        angle_arc(ax, pts[i], before[i], THETA[i], radii[i], rf"$\theta_{i + 1}$", colours[i], text_radius=radii[i] + 0.13)
    draw_base(ax)
    draw_links(ax, pts)
    draw_gripper(ax, pts[-1], phi[-1])
    ax.plot(*pts[-1], "o", color="k", ms=5, zorder=6)
    for i in range(3):  # link lengths on the left of each link (the angle arcs are on its right)
        mid = 0.5 * (pts[i] + pts[i + 1])
        normal = np.array([-np.sin(phi[i]), np.cos(phi[i])])
        upright = np.degrees(phi[i]) if phi[i] <= np.pi / 2 else np.degrees(phi[i]) - 180
        ax.text(
            *(mid + 0.14 * normal),
            rf"$l_{i + 1} = {float(ARM.lengths[i]):.1f}$ m",
            fontsize=FONT + 1,
            ha="center",
            va="center",
            rotation=upright,
            rotation_mode="anchor",
        )
    ax.annotate("base (0, 0)", (0, -0.21), xytext=(0.3, -0.3), fontsize=FONT, va="center", arrowprops=dict(arrowstyle="-", color="0.3", lw=0.8))
    tip = pts[-1]
    ax.annotate(
        f"T (gripper)\n({tip[0]:.2f}, {tip[1]:.2f}) m",
        tip,
        xytext=(tip[0] + 0.28, tip[1] + 0.12),
        fontsize=FONT,
        va="center",
        arrowprops=dict(arrowstyle="-", color="0.3", lw=0.8),
    )
    for i, (dx, dy, ha) in enumerate(((-0.08, 0.06, "right"), (0.03, -0.07, "left"), (0.03, -0.07, "left"))):  # clear of links and arcs
        ax.text(pts[i][0] + dx, pts[i][1] + dy, f"J{i + 1}", fontsize=FONT - 1, color="0.25", ha=ha, va="top" if dy < 0 else "bottom")
    deg = ", ".join(f"{np.degrees(t):.0f}°" for t in THETA)
    ax.set_title(
        f"Default arm (jaxfdi.Arm()), θ = ({deg})\n$\\theta_i$ relative to the previous link (dashed), each joint in [0, π/2] (grey)", fontsize=FONT + 1
    )
    ax.set_xlim(-0.45, 1.95)
    ax.set_ylim(-0.45, 2.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)", fontsize=FONT)
    ax.set_ylabel("y (m)", fontsize=FONT)
    ax.tick_params(labelsize=FONT - 1)
    ax.grid(alpha=0.25)
    return save_figure(fig, out / "arm.png")


# --------------------------------------------------------------------------- block diagrams


UNIT = 0.5  # inches per diagram unit: box sizes below are measured text widths plus padding
R = 0.28  # radius of a summing junction
X = {"u": 9.2, "model_sum": 10.1, "theta_r": 15.5, "residual_sum": 17.2, "y": 20.2}  # x of the vertical signal lines


class Diagram:
    """Boxes, summing junctions and signal lines on one axes in diagram units (y up)."""

    def __init__(self, ax):
        self.ax = ax

    def box(self, x, y, w, h, text, fill, fontsize=FONT):
        """A rounded box centred at ``(x, y)``; returns its edges ``(left, right, bottom, top)``."""
        pad = 0.08
        self.ax.add_patch(
            FancyBboxPatch(
                (x - w / 2 + pad, y - h / 2 + pad), w - 2 * pad, h - 2 * pad, boxstyle=f"round,pad={pad}", facecolor=fill, edgecolor="k", lw=1.3, zorder=2
            )
        )
        self.ax.text(x, y, text, ha="center", va="center", fontsize=fontsize, zorder=3, linespacing=1.35)
        return x - w / 2, x + w / 2, y - h / 2, y + h / 2

    def summer(self, x, y, signs, r=R):
        """A summing junction; ``signs`` maps an input side ("left", "right", "top", "bottom") to "+" or "−"."""
        self.ax.add_patch(Circle((x, y), r, facecolor="white", edgecolor="k", lw=1.3, zorder=2))
        self.ax.text(x, y, "Σ", ha="center", va="center", fontsize=FONT, zorder=3)
        where = {"left": (-1.5, 1.1), "right": (1.5, 1.1), "top": (-1.1, 1.6), "bottom": (-1.1, -1.6)}
        for side, sign in signs.items():
            dx, dy = where[side]
            self.ax.text(x + dx * r, y + dy * r, sign, ha="center", va="center", fontsize=FONT + 2, weight="bold", zorder=3)

    def line(self, *points, arrow=True, dashed=False, colour="k"):
        """A signal line through ``points``, with an arrow head at the last one."""
        pts = np.asarray(points, float)
        self.ax.plot(pts[:, 0], pts[:, 1], "--" if dashed else "-", color=colour, lw=1.5, zorder=1)
        if arrow:  # the head alone, on the last 0.3 units (a dashed line stays dashed)
            step = pts[-1] - pts[-2]
            start = pts[-1] - 0.3 * step / np.hypot(*step)
            self.ax.annotate(
                "", xy=pts[-1], xytext=start, arrowprops=dict(arrowstyle="-|>", color=colour, lw=1.5, mutation_scale=16, shrinkA=0, shrinkB=0), zorder=4
            )

    def dot(self, x, y):
        self.ax.add_patch(Circle((x, y), 0.07, color="k", zorder=4))

    def label(self, x, y, text, ha="center", va="bottom", colour="k", fontsize=FONT, **kw):
        self.ax.text(x, y, text, ha=ha, va=va, fontsize=fontsize, color=colour, zorder=5, **kw)


def real_loop(d: Diagram, rows, gripper: bool):
    """Set point, PI controller (eq. 2), real joint with the blocking fault, encoder, y fed back."""
    top, yfb = rows["top"], rows["feedback"]
    sp = d.box(1.4, top, 2.4, 2.0, "set point\n$v(t)$\nquintic moves", SUPER_FILL)
    d.summer(3.6, top, {"left": "+", "bottom": "−"})
    pi = d.box(6.5, top, 4.2, 2.0, "PI controller (eq. 2)\n$u = \\mathrm{sat}(K_p e + K_i \\int e\\,dt)$", PLANT_FILL)
    joint = d.box(12.9, top, 4.2, 2.0, "real joint (eq. 8)\nblocking fault\n$K_D$, $\\theta_0$ (eq. 10-12)", PLANT_FILL)
    enc = d.box(17.6, top, 3.2, 2.0, "encoder\n$y = \\theta_r + N(0, \\sigma_e^2)$", PLANT_FILL)
    d.line((sp[1], top), (3.6 - R, top))
    d.line((3.6 + R, top), (pi[0], top))
    d.label(4.05, top + 0.1, "$e$")
    d.line((pi[1], top), (joint[0], top))
    d.dot(X["u"], top)
    d.label(0.5 * (X["u"] + joint[0]), top + 0.1, "$u$")
    d.line((joint[1], top), (enc[0], top))
    d.label(0.5 * (joint[1] + enc[0]), top - 0.12, "$\\theta_r$", va="top")  # below: the gripper branch leaves upwards
    d.line((enc[1], top), (21.0, top))
    d.dot(X["y"], top)
    d.label(20.7, top + 0.1, "$y$")
    d.line((X["y"], top), (X["y"], yfb), (3.6, yfb), (3.6, top - R))
    d.dot(X["y"], yfb)
    d.label(16.0, yfb + 0.08, "$y$ (measured angle)")
    if not gripper:
        return sp, None
    grip = d.box(
        18.3, rows["gripper"], 4.6, 2.0, "gripper position (fig. 6)\nkinematics of all real joints\n$X_g = T(\\theta_r) + N(0, \\sigma_g^2)$", PLANT_FILL
    )
    d.line((X["theta_r"], top), (X["theta_r"], rows["gripper"]), (grip[0], rows["gripper"]))
    d.dot(X["theta_r"], top)
    return sp, grip


def observer(d: Diagram, rows):
    """The FDI structure proper (eq. 3-5): the nominal model driven by u + x_c1 and the corrective PI on y - y_m."""
    top, mid, low = rows["top"], rows["mid"], rows["low"]
    d.ax.add_patch(FancyBboxPatch((9.75, 1.85), 8.65, 5.2, boxstyle="round,pad=0.1", facecolor="none", edgecolor="tab:orange", lw=1.2, ls="--", zorder=0))
    d.label(18.3, 1.95, "FDI structure (fig. 2)", ha="right", colour="tab:orange", fontsize=FONT - 1, style="italic")
    xs2, xs3 = X["model_sum"], X["residual_sum"]
    d.summer(xs2, mid, {"left": "+", "bottom": "+"})
    model = d.box(12.9, mid, 4.2, 1.7, "nominal model (eq. 8)\ninput $u + x_{c1}$, output $y_m$", FDI_FILL)
    d.line((X["u"], top), (X["u"], mid), (xs2 - R, mid))
    d.dot(X["u"], mid)
    d.line((xs2 + R, mid), (model[0], mid))
    d.summer(xs3, mid, {"right": "+", "left": "−"})
    d.line((model[1], mid), (xs3 - R, mid))
    d.label(0.5 * (model[1] + xs3), mid + 0.1, "$y_m$")
    d.line((X["y"], rows["feedback"]), (X["y"], mid), (xs3 + R, mid))
    corr = d.box(12.9, low, 4.2, 2.0, "corrective PI (eq. 3-5)\n$x_{c1} = K_R\\,(y - y_m)$\n$+\\;K_I \\int (y - y_m)\\,dt$", FDI_FILL)
    d.line((xs3, mid - R), (xs3, low), (corr[1], low))
    d.label(xs3 + 0.15, 0.5 * (mid + low), "$y - y_m$", ha="left", va="center")
    d.line((corr[0], low), (xs2, low), (xs2, mid - R))
    d.dot(xs2, low)
    d.label(xs2 + 0.12, 0.5 * (mid + low) + 0.1, "$x_{c1}$", ha="left", va="center")


def detection(d: Diagram, rows, set_point, gripper: bool = False):
    """The detector on x_c1 (adaptive threshold with the command) and the supervisor it informs;
    with ``gripper`` also the gripper residual r_g and the diagnosis of section 5."""
    low, bottom = rows["low"], rows["bottom"]
    text = "detector (per joint)\n$s = |x_{c1}| - a\\,e$,  $e$ = low-passed $|u|$\nalarm when $s > h$ for $m$ samples"
    if gripper:
        text = (
            "detector + diagnosis (section 5)\nalarms $s > h$, $|r_g| > h_g$ ($m$ samples)\n"
            "faulty: actuator $i$, encoder $i$,\nthe gripper sensor, or ambiguous"
        )
    det = d.box(9.6, bottom, 6.0, 2.2, text, DETECT_FILL)
    d.line((X["u"], rows["mid"]), (X["u"], det[3]))
    d.label(X["u"] - 0.12, 0.5 * (low + det[3]), "$u$", ha="right", va="center")
    d.line((X["model_sum"], low), (X["model_sum"], det[3]))
    sup = d.box(1.8, bottom, 3.2, 2.0, "supervisor\n(section 4,\nsteps 1-4)", SUPER_FILL)
    d.line((det[0], bottom), (sup[1], bottom))
    d.label(0.5 * (det[0] + sup[1]), bottom + 0.12, "alarm,\nisolated joints,\n$\\hat\\theta_0$ = mean of $y$", fontsize=FONT - 1)
    d.line((1.4, sup[3]), (1.4, set_point[2]), dashed=True, colour="0.3")
    d.label(1.6, 0.5 * (sup[3] + set_point[2]), "re-plan $v$,\nswitch off the\nblocked joints' PI", ha="left", va="center", fontsize=FONT - 1, colour="0.3")
    return det


def fdi_diagram(ax, gripper: bool = False):
    """The FDI structure of fig. 2 (one observer per joint, all joints alike); with
    ``gripper`` also the gripper output X_g of section 5 (fig. 6): its residual
    r_g = X_g - T(y) in the detector and the diagnosis (``jaxfdi.core.diagnosis``)."""
    d = Diagram(ax)
    rows = {"gripper": 11.9, "top": 9.0, "feedback": 7.45, "mid": 5.9, "low": 3.2, "bottom": 0.4}
    set_point, grip = real_loop(d, rows, gripper)
    observer(d, rows)
    det = detection(d, rows, set_point, gripper=grip is not None)
    if grip is not None:  # X_g feeds the detector: the gripper residual r_g = X_g - T(y) (core.diagnosis)
        xr, yb, xin = 21.7, -1.5, 11.6
        d.line((grip[1], rows["gripper"]), (xr, rows["gripper"]), (xr, yb), (xin, yb), (xin, det[2]), colour="tab:red")
        d.label(
            0.5 * (xin + xr), yb - 0.12, "gripper residual $r_g = X_g - T(y)$ to the detector and the diagnosis", va="top", colour="tab:red", fontsize=FONT - 1
        )
        d.label(xr + 0.15, 4.2, "$X_g$ — in the detector (section 5)", ha="left", va="center", rotation=90, colour="tab:red")


def diagram_limits(gripper: bool):
    return ((-0.1, 22.6), (-2.4, 13.2)) if gripper else ((-0.1, 21.3), (-0.9, 10.2))


def fdi_figure(out: Path, gripper: bool = False) -> Path:
    (x0, x1), (y0, y1) = diagram_limits(gripper)
    fig, ax = new_figure(figsize=((x1 - x0) * UNIT, (y1 - y0) * UNIT))
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1)
    fdi_diagram(ax, gripper)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.axis("off")
    title = "FDI structure of fig. 2 as jaxfdi implements it (one observer per joint)"
    if gripper:
        title = "FDI structure with the gripper output of section 5 / fig. 6 ($r_g = X_g - T(y)$ in the detector, diagnosis of the faulty part)"
    ax.set_title(title, fontsize=FONT + 2)
    return save_figure(fig, out / ("fdi_structure_gripper.png" if gripper else "fdi_structure.png"))


# --------------------------------------------------------------------------- fault zones


def zones_figure(out: Path) -> Path:
    lock = jaxfdi.Lock.from_joints({3: 0.0})
    extent = (-1.55, 2.55, -0.8, 2.55)
    fig, ax = new_figure(figsize=(8.0, 6.4))
    plot_zone(ARM, jaxfdi.Lock.free(), ax=ax, color="0.45", extent=extent, label="zone 0: no joint blocked")
    plot_zone(ARM, lock, ax=ax, color="tab:red", extent=extent, label="zone III: joint 3 blocked at θ3 = 0")
    theta = np.array([0.35, 0.85, 0.0])
    pts = np.asarray(jaxfdi.joint_positions(ARM, theta))
    assert bool(jaxfdi.is_reachable(ARM, lock, pts[-1]))
    draw_links(ax, pts, colour="k", lw=4.0, label=f"arm at θ = ({np.degrees(theta[0]):.0f}°, {np.degrees(theta[1]):.0f}°, 0°)")
    ax.plot(*pts[-1], "o", color="tab:red", ms=7, mec="k", zorder=5)
    ax.annotate("T", pts[-1], xytext=(8, -2), textcoords="offset points", fontsize=FONT + 1, weight="bold")
    ax.add_patch(Rectangle(pts[2] - 0.06, 0.12, 0.12, facecolor="tab:red", edgecolor="k", zorder=6))
    ax.plot([0], [0], "k^", ms=9, zorder=7)
    ax.annotate("base", (0, 0), xytext=(0.1, -0.2), fontsize=FONT - 1, ha="left")
    ax.annotate(
        "joint 3 blocked at θ3 = 0 rad:\nlinks 2 and 3 stay in line,\nthe tip moves with θ1, θ2 only",
        pts[2],
        xytext=(1.45, -0.7),
        fontsize=FONT,
        ha="center",
        va="bottom",
        bbox=dict(boxstyle="round,pad=0.3", facecolor="white", edgecolor="0.6", alpha=0.95),
        arrowprops=dict(arrowstyle="-|>", color="k", lw=1.2, connectionstyle="arc3,rad=0.25", shrinkB=6),
        zorder=8,
    )
    ax.legend(loc="lower left", fontsize=FONT - 1, framealpha=0.95)
    ax.set_title("Fault zone III (θ3 blocked at 0) against zone 0: exact reachable tip sets", fontsize=FONT + 1)
    ax.tick_params(labelsize=FONT - 1)
    return save_figure(fig, out / "fault_zones.png")


def overview_figure(out: Path) -> Path:
    """The problem at a glance: joint 2 blocks during a move; the detector isolates it, and
    the supervisor re-plans joints 1 and 3 inside the fault zone of the blocked arm (one
    simulated run each: a target it reaches, and one it cannot, where it raises the alarm)."""
    cases = [([0.2, 1.2, 0.2], [1.1, 0.3, 1.0]), ([0.2, 0.3, 0.2], [1.3, 1.3, 0.2])]
    sc = jaxfdi.make_scenarios([c[0] for c in cases], [c[1] for c in cases], move_start=0.1, move_duration=1.0, fault=[0, 1, 0], onset=0.45, seed=[1, 2])
    m, traj = jaxfdi.simulate(sc, n_steps=3000, record=True, supervisor=True)
    fig, axes = new_figure(1, 2, figsize=(11.5, 5.4), squeeze=False)
    for c, ax in enumerate(axes[0]):
        theta0 = float(np.asarray(m.theta0_true)[c, 1])
        lock = jaxfdi.Lock.from_joints({2: theta0})
        extent = (-1.7, 2.55, -0.4, 2.55)
        plot_zone(ARM, jaxfdi.Lock.free(), ax=ax, color="0.55", extent=extent, label="zone 0: every joint free", grid=160)
        plot_zone(ARM, lock, ax=ax, color="tab:red", extent=extent, label=f"fault zone: J2 blocked at {theta0:.2f} rad", grid=160)
        tip = np.asarray(traj.tip)[c]
        onset = int(round(0.45 / float(jaxfdi.default_params().dt)))
        ax.plot(tip[:onset, 0], tip[:onset, 1], color="tab:blue", lw=1.6, label="tip before the fault")
        ax.plot(tip[onset:, 0], tip[onset:, 1], color="tab:green", lw=1.8, label="tip after it: re-planned")
        target = np.asarray(jaxfdi.forward_kinematics(ARM, np.asarray(sc.theta_goal)[c]))
        ax.plot(*target, "x", color="k", ms=10, mew=2.2, label="target")
        draw_links(ax, np.asarray(jaxfdi.joint_positions(ARM, np.asarray(sc.theta_start)[c])), colour="0.3", lw=3.0, alpha=0.6)
        draw_links(ax, np.asarray(jaxfdi.joint_positions(ARM, np.asarray(m.final_theta)[c])), colour="k", lw=3.5)
        outcome = "alarm: can't reach, nearest point" if bool(np.asarray(m.alarm_unreachable)[c]) else "target reached with J1, J3"
        ax.set_title(
            f"isolated after {float(np.asarray(m.isolation_delay)[c]) * 1e3:.0f} ms; {outcome}\nfinal error {float(np.asarray(m.final_tip_error)[c]) * 1e3:.1f} mm",
            fontsize=FONT - 1,
        )
        ax.legend(loc="lower left", fontsize=FONT - 3, framealpha=0.95)
    fig.suptitle("Joint 2 blocks during a move: detect, isolate, re-plan inside the fault zone or raise the alarm", fontsize=FONT + 1)
    fig.tight_layout()
    return save_figure(fig, out / "overview.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "figures"), help="output folder (default: docs/figures)")
    args = ap.parse_args()
    out = Path(args.out)
    for path in (overview_figure(out), arm_figure(out), fdi_figure(out), fdi_figure(out, gripper=True), zones_figure(out)):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
