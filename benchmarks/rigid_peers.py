"""Two peers of ``jaxfdi.simulate`` on the coupled rigid-body plant (``plant="rigid"``), for
benchmarks/bench_rigid.py: the same model written as a user would without JAX.

The model (src/jaxfdi/sim/loop.py, src/jaxfdi/dynamics/): per sample ``n``, encoder reading
``y = theta`` (noise off), quintic set point, PI with saturation and clamping anti-windup, the
observer's ``x_c1 = K_R (y - y_m) + K_I q``; the real arm over one sample ``dt`` by classical RK4
with ``substeps`` sub-steps, the motor voltage held (torque ``k_u u - k_w omega`` with back-EMF,
re-evaluated at every stage), friction ``viscous omega + coulomb tanh(omega / width)``, fully
blocked joints braked (velocity 0 at every sub-step start, acceleration 0, angle kept), the
blocking fault ``(1 - k) x_free + k (theta, 0)``; the observer's model driven by ``u + x_c1``
(option (a): the nominal decoupled servos, exact ZOH; option (b): the nominal rigid arm, the
same RK4 step without brakes), ``q += dt (y - y_m)``; the alarm logic (statistic ``r - a e``,
``m`` consecutive samples, latched alarm step and ``theta0_hat``).

- ``simulate_numpy``: a vectorised numpy batch. Arrays over scenarios, a Python loop over
  samples, sub-steps and RK4 stages; the closed forms of ``jaxfdi.dynamics.chain`` (mass matrix
  through absolute angles and suffix sums, centrifugal and gravity bias, ``L D L^T`` solve)
  ported entry by entry onto (B,) arrays; per-joint element-wise work on (J, B) arrays; one
  ``np.cos`` and one ``np.sin`` call per stage on the stacked angles; brake masks only applied
  once some joint of the batch is locked. float32 or float64.
- ``simulate_pinocchio``: a per-scenario Python loop whose accelerations come from
  ``pinocchio.aba`` (revolute-z chain built with ``pin.Model()``, armature in
  ``model.armature``, gravity ``(0, -g, 0)``); the controller, observer and integrator in numpy
  (J,) vectors. Braked joints: from the onset of a blocking fault the locked joints are frozen
  into a reduced pinocchio model at their blocking angles (as tests/test_dynamics.py checks
  against ``forward_dynamics(..., locked)``), whose ``aba`` gives the free joints' accelerations.
  float64 (pinocchio's scalar type).

Left out by both (jaxfdi computes them in its streamed metrics): encoder noise and the
noise-free observer twin (signature and noise peaks), the ``k_hat`` sums, the peak healthy
statistic, joint travel, the blocking angle at onset and the final ``Metrics`` summary; with
encoder noise off the twin is the observer itself and jaxfdi skips it too.
"""

from __future__ import annotations

import numpy as np

import jaxfdi
from jaxfdi.dynamics import FIELDS, RigidArm

SCENARIO_FIELDS = ("theta_start", "theta_goal", "move_start", "move_duration", "fault", "onset", "encoder_noise")
RK4_NODES = (0.0, 0.5, 0.5, 1.0)
RK4_WEIGHTS = (1.0 / 6.0, 2.0 / 6.0, 2.0 / 6.0, 1.0 / 6.0)


def peer_inputs(scenarios, params=None) -> dict:
    """A jaxfdi ``Scenario`` batch on the rigid plant and its ``SimParams`` (default
    ``default_params()``, observer option (a)) as plain float64 numpy arrays and numbers:
    scenario fields (B, ...), ``plant`` (field -> (B, J), gravity (B,)), ``substeps``, the
    gains, and ``model``: ``("servo", a (J, 2, 2), b (J, 2))`` or ``("rigid", fields, substeps)``."""
    params = jaxfdi.default_params() if params is None else params
    sc = scenarios
    if not isinstance(sc.plant, RigidArm):
        raise ValueError("the peers simulate the rigid plant: sample_scenarios(..., plant='rigid')")
    inp = {name: np.asarray(getattr(sc, name), np.float64) for name in SCENARIO_FIELDS}
    if np.any(inp["encoder_noise"] != 0):
        raise ValueError("the peers have no encoder noise: sample_scenarios(..., encoder_noise=0.0)")
    inp["plant"] = {k: np.asarray(getattr(sc.plant, k), np.float64) for k in FIELDS}
    inp["substeps"] = int(sc.plant.substeps)
    model = params.observer.model
    if isinstance(model, RigidArm):
        inp["model"] = ("rigid", {k: np.asarray(getattr(model, k), np.float64) for k in FIELDS}, int(model.substeps))
    else:
        inp["model"] = ("servo", np.asarray(model.a, np.float64), np.asarray(model.b, np.float64))
    c, o, d = params.controller, params.observer, params.detector
    inp.update(dt=float(params.dt), kp=np.asarray(c.kp), ki=np.asarray(c.ki), u_max=np.asarray(c.u_max), k_r=np.asarray(o.k_r), k_i=np.asarray(o.k_i))
    inp.update(threshold=np.asarray(d.threshold), effort_gain=np.asarray(d.effort_gain), hold=int(d.hold))
    inp.update(smoothing=float(d.smoothing), effort_pole=float(d.effort_pole))
    return {k: (np.asarray(v, np.float64) if k in ("kp", "ki", "u_max", "k_r", "k_i", "threshold", "effort_gain") else v) for k, v in inp.items()}


def quintic(inp: dict) -> tuple:
    """Coefficients ``(c0, c3, c4, c5)`` (B, J) of each scenario's move from rest (``c1 = c2 = 0``)."""
    d = inp["theta_goal"] - inp["theta_start"]
    return inp["theta_start"], 10.0 * d, -15.0 * d, 6.0 * d


# ---------------------------------------------------------------- vectorised numpy batch


class ChainNumpy:
    """Constants of a batch of arms (or one arm) for the numpy batch: per joint (B,) or 0-d
    arrays (entry lists) and (J, B) or (J, 1) arrays (element-wise work), in ``dtype``."""

    def __init__(self, fields: dict, dtype):
        f = {k: np.asarray(v, np.float64) for k, v in fields.items()}
        n = f["lengths"].shape[-1]
        col = lambda x: np.ascontiguousarray(np.reshape(x, (-1, n)).T, dtype)  # (B, J) -> (J, B), (J,) -> (J, 1)
        length, mass, com = f["lengths"].T, f["masses"].T, f["com"].T  # (J, ...) float64
        outer = [mass[a + 1 :].sum(0) for a in range(n)]
        g = [mass[a] * com[a] + length[a] * outer[a] for a in range(n)]
        w = [[None] * n for _ in range(n)]
        for a in range(n):
            w[a][a] = mass[a] * com[a] ** 2 + length[a] ** 2 * outer[a]
            for b in range(a + 1, n):
                w[a][b] = w[b][a] = length[a] * g[b]
        cast = lambda x: np.asarray(x, dtype)
        self.n = n
        self.dtype = np.dtype(dtype)
        self.w = [[cast(x) for x in row] for row in w]
        self.diag = [cast(w[a][a] + f["inertia"].T[a]) for a in range(n)]  # W_aa + I_a
        self.armature = [cast(x) for x in f["armature"].T]
        self.gravity_g = [cast(f["gravity"] * g[a]) for a in range(n)]  # g G_a
        k_u = f["gear"] * f["torque_constant"] / f["resistance"]
        self.k_u, self.k_w = col(k_u), col(k_u * f["back_emf"] * f["gear"])
        self.viscous, self.coulomb, self.width = col(f["viscous"]), col(f["coulomb"]), col(f["coulomb_width"])
        self.pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
        self.pair = {ab: i for i, ab in enumerate(self.pairs)}


def prefix_sums(x) -> list:
    """``[x[0], x[0] + x[1], ...]`` of the rows of ``x (J, B)`` (``np.cumsum`` along axis 0 is
    several times slower for 3 rows)."""
    out = [x[0]]
    for row in x[1:]:
        out.append(out[-1] + row)
    return out


def mass_numpy(c: ChainNumpy, cos) -> list:
    """The mass matrix ``m[j][k]`` ((B,) arrays) from the cosines of the angle differences."""
    n, pair = c.n, c.pair
    # M^phi, then suffix sums over both indices, armature on the diagonal
    mphi = [[None] * n for _ in range(n)]
    for a in range(n):
        mphi[a][a] = c.diag[a]
        for b in range(a + 1, n):
            mphi[a][b] = mphi[b][a] = c.w[a][b] * cos[pair[a, b]]
    rows = [None] * n
    for j in reversed(range(n)):
        rows[j] = list(mphi[j]) if j == n - 1 else [mphi[j][b] + rows[j + 1][b] for b in range(n)]
    m = [[None] * n for _ in range(n)]
    for j in range(n):
        acc = None
        for k in reversed(range(n)):
            acc = rows[j][k] if acc is None else acc + rows[j][k]
            if k >= j:
                m[j][k] = acc + c.armature[j] if k == j else acc
        for k in range(j):
            m[j][k] = m[k][j]
    return m


def engage_numpy(c: ChainNumpy, th, om, locked):
    """Velocities just after the brakes of ``locked`` (J, B) engage: the free joints keep their
    momenta (jaxfdi.dynamics.integrate.engage), the locked ones stop."""
    phi = prefix_sums(th)
    m = np.stack([np.stack(row) for row in mass_numpy(c, np.cos(np.stack([phi[b] - phi[a] for a, b in c.pairs])))])  # (J, J, B)
    m = np.moveaxis(m, -1, 0)  # (B, J, J)
    lk, free = locked.T, ~locked.T  # (B, J)
    rhs = np.einsum("bjk,bk->bj", m, np.where(lk, om.T, 0.0))
    eye = np.broadcast_to(np.eye(c.n, dtype=m.dtype), m.shape)
    both = free[:, :, None] & free[:, None, :]
    mm = np.where(both, m, np.where(lk[:, :, None] & np.eye(c.n, dtype=bool), eye, 0.0))
    delta = np.linalg.solve(mm, np.where(free, rhs, 0.0)[..., None])[..., 0]
    return np.where(locked, 0.0, om + delta.T).astype(om.dtype)


def accelerations_numpy(c: ChainNumpy, th, om, tau, locked=None):
    """``M(theta) a = tau - h(theta, omega)`` for (J, B) arrays, locked joints (a (J, B) bool
    mask or None) held: their rows and columns of ``M`` become identity rows, ``a = 0``."""
    n, pair = c.n, c.pair
    phi = prefix_sums(th)  # absolute angles
    rel = [phi[b] - phi[a] for a, b in c.pairs]  # phi_b - phi_a, a < b
    cos = np.cos(np.stack(rel + phi))
    sin = np.sin(np.stack(rel))
    cos_abs = cos[len(rel) :]
    m = mass_numpy(c, cos)
    # bias: centrifugal terms in absolute rates and gravity, then suffix sums
    sq = [r * r for r in prefix_sums(om)]
    hphi = []
    for a in range(n):
        h = c.gravity_g[a] * cos_abs[a]
        for b in range(n):
            if b < a:
                h = h + c.w[a][b] * sin[pair[b, a]] * sq[b]
            elif b > a:
                h = h - c.w[a][b] * sin[pair[a, b]] * sq[b]
        hphi.append(h)
    rhs, acc = [None] * n, None
    for j in reversed(range(n)):
        acc = hphi[j] if acc is None else acc + hphi[j]
        rhs[j] = tau[j] - acc
    if locked is not None:
        free = ~locked
        for j in range(n):
            for k in range(n):
                m[j][k] = np.where(free[j], m[j][k], 1.0) if j == k else np.where(free[j] & free[k], m[j][k], 0.0)
            rhs[j] = np.where(free[j], rhs[j], 0.0)
    # L D L^T
    low = [[None] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        d[j] = m[j][j]
        for k in range(j):
            d[j] = d[j] - low[j][k] * low[j][k] * d[k]
        for i in range(j + 1, n):
            x = m[i][j]
            for k in range(j):
                x = x - low[i][k] * low[j][k] * d[k]
            low[i][j] = x / d[j]
    y = [None] * n
    for i in range(n):
        y[i] = rhs[i]
        for k in range(i):
            y[i] = y[i] - low[i][k] * y[k]
    out = np.empty_like(th)
    for i in reversed(range(n)):
        x = y[i] / d[i]
        for k in range(i + 1, n):
            x = x - low[k][i] * out[k]
        out[i] = x
    if locked is not None:
        out[locked] = 0.0
    return out


def rigid_step_numpy(c: ChainNumpy, th, om, u, dt, substeps: int, locked=None):
    """One sample of the arms (``th, om, u``: (J, B)) by RK4 sub-steps with brakes (``locked``
    (J, B) bools or None); returns ``(theta, omega)``."""
    F = c.dtype.type
    h = F(dt) / F(substeps)
    drive_u = c.k_u * u
    zero = F(0)
    if locked is not None and np.any(locked & (om != zero)):  # brakes engaging
        om = engage_numpy(c, th, om, locked)
    for _ in range(substeps):
        th0 = th
        om0 = om if locked is None else np.where(locked, zero, om)
        acc_th = acc_om = None
        k_th = k_om = None
        for s, (node, weight) in enumerate(zip(RK4_NODES, RK4_WEIGHTS)):
            if s == 0:
                ths, oms = th0, om0
            else:
                step = F(node) * h
                ths, oms = th0 + step * k_th, om0 + step * k_om
            tau = drive_u - c.k_w * oms - (c.viscous * oms + c.coulomb * np.tanh(oms / c.width))
            a = accelerations_numpy(c, ths, oms, tau, locked)
            w = F(weight)
            acc_th = w * oms if s == 0 else acc_th + w * oms
            acc_om = w * a if s == 0 else acc_om + w * a
            k_th, k_om = oms, a
        th = th0 + h * acc_th
        om = om0 + h * acc_om
        if locked is not None:
            th = np.where(locked, th0, th)
            om = np.where(locked, zero, om)
    return th, om


def simulate_numpy(inp: dict, n_steps: int, dtype=np.float32, record: bool = False) -> dict:
    """Runs the batch ``inp`` (``peer_inputs``) for ``n_steps`` samples in ``dtype``.

    Returns numpy arrays: ``final_theta`` (B, J), ``alarm_step`` (B, J) (``n_steps``: none),
    ``theta0_hat`` (B, J) (nan: no alarm) and, with ``record``, ``theta`` (B, N, J), the true
    angles at the start of every sample (jaxfdi's ``Trajectory.theta``)."""
    F = np.dtype(dtype).type
    T = lambda x: np.ascontiguousarray(np.asarray(x, np.float64).T, dtype)  # (B, J) -> (J, B)
    col = lambda x: np.asarray(x, dtype)[:, None]  # (J,) shared -> (J, 1)
    plant = ChainNumpy(inp["plant"], dtype)
    kind = inp["model"][0]
    if kind == "rigid":
        model = ChainNumpy(inp["model"][1], dtype)
        model_substeps = inp["model"][2]
    else:
        ma, mb = np.asarray(inp["model"][1], dtype), np.asarray(inp["model"][2], dtype)
        m00, m01, m10, m11, n0, n1 = (x[:, None] for x in (ma[:, 0, 0], ma[:, 0, 1], ma[:, 1, 0], ma[:, 1, 1], mb[:, 0], mb[:, 1]))
    dt, substeps = F(inp["dt"]), inp["substeps"]
    kp, ki, umax, kr, kq, thr, ag = (col(inp[k]) for k in ("kp", "ki", "u_max", "k_r", "k_i", "threshold", "effort_gain"))
    sm, pole, hold = F(inp["smoothing"]), F(inp["effort_pole"]), inp["hold"]
    c0, c3, c4, c5 = (T(x) for x in quintic(inp))
    t0, dur, onset = (np.asarray(inp[k], dtype) for k in ("move_start", "move_duration", "onset"))
    fault = T(inp["fault"])
    th = c0.copy()
    om = np.zeros_like(th)
    thm, omm = th.copy(), np.zeros_like(th)
    z, q, res, eff, ysum = (np.zeros_like(th) for _ in range(5))
    count = np.zeros(th.shape, np.int64)
    alarm = np.full(th.shape, n_steps, np.int64)
    that = np.full(th.shape, np.nan, dtype)
    zero, one = F(0), F(1)
    rec = np.empty((n_steps,) + th.shape, dtype) if record else None
    for n in range(n_steps):
        t = F(n) * dt
        y = th
        if record:
            rec[n] = th
        s = np.clip((t - t0) / dur, zero, one)
        v = c0 + s * (s * (s * (c3 + s * (c4 + s * c5))))
        e = v - y
        unsat = kp * e + ki * z
        u = np.clip(unsat, -umax, umax)
        winding = ((unsat > umax) & (e > zero)) | ((unsat < -umax) & (e < zero))
        z = z + np.where(winding, zero, dt * e)
        xc1 = kr * (y - thm) + kq * q
        active = t >= onset
        if active.any():
            k = np.where(active, fault, zero)
            locked = k >= one
            th_f, om_f = rigid_step_numpy(plant, th, om, u, dt, substeps, locked if locked.any() else None)
            th_n, om = (one - k) * th_f + k * th, (one - k) * om_f
        else:
            th_n, om = rigid_step_numpy(plant, th, om, u, dt, substeps)
        vm = u + xc1
        q_n = q + dt * (y - thm)
        if kind == "rigid":
            thm, omm = rigid_step_numpy(model, thm, omm, vm, dt, model_substeps)
        else:
            thm, omm = n0 * vm + m00 * thm + m01 * omm, n1 * vm + m10 * thm + m11 * omm
        q = q_n
        res = sm * res + (one - sm) * np.abs(xc1)
        eff = pole * eff + (one - pole) * np.abs(u)
        over = res - ag * eff > thr
        count = np.where(over, count + 1, 0)
        ysum = np.where(over, ysum + y, zero)
        newly = (count >= hold) & (alarm == n_steps)
        if newly.any():
            alarm = np.where(newly, n, alarm)
            that = np.where(newly, ysum / np.maximum(count, 1).astype(dtype), that)
        th = th_n
    out = dict(final_theta=th.T.copy(), alarm_step=alarm.T.copy(), theta0_hat=that.T.copy())
    if record:
        out["theta"] = np.transpose(rec, (2, 0, 1)).copy()
    return out


# ---------------------------------------------------------------- per-scenario pinocchio loop


def pinocchio_arm(pin, f: dict, locked=None, theta=None):
    """The arm of one scenario (``f``: field -> (J,) float64, gravity ()) as a pinocchio chain of
    revolute-z joints, gravity along -y, the armature in ``model.armature``. With ``locked``
    (J,) bools the locked joints are frozen at their angles ``theta``: their link hangs on the
    previous free joint through a fixed placement (the reduced model)."""
    n = len(f["lengths"])
    locked = np.zeros(n, bool) if locked is None else np.asarray(locked, bool)
    model = pin.Model()
    parent, above = 0, pin.SE3.Identity()
    for i in range(n):
        place = above * pin.SE3(np.eye(3), np.array([f["lengths"][i - 1] if i else 0.0, 0.0, 0.0]))
        if locked[i]:
            above = place * pin.SE3(pin.utils.rotate("z", float(theta[i])), np.zeros(3))
        else:
            parent, above = model.addJoint(parent, pin.JointModelRZ(), place, f"joint{i + 1}"), pin.SE3.Identity()
        inertia = np.diag([f["inertia"][i]] * 3)  # only zz acts in the plane
        model.appendBodyToJoint(parent, pin.Inertia(float(f["masses"][i]), np.array([f["com"][i], 0.0, 0.0]), inertia), above)
    model.gravity.linear = np.array([0.0, -float(f["gravity"]), 0.0])
    model.armature = np.asarray(f["armature"], np.float64)[~locked]
    return model


class PinArm:
    """One arm for the pinocchio loop: its model, data, motor and friction constants, and the
    reduced model of the joints locked so far (built once, at the lock)."""

    def __init__(self, pin, f: dict):
        self.pin, self.f = pin, f
        self.model = pinocchio_arm(pin, f)
        self.data = self.model.createData()
        self.k_u = f["gear"] * f["torque_constant"] / f["resistance"]
        self.k_w = self.k_u * f["back_emf"] * f["gear"]
        self.viscous, self.coulomb, self.width = f["viscous"], f["coulomb"], f["coulomb_width"]
        self.locked = None  # (J,) bools of the reduced model
        self.reduced = None

    def lock(self, locked, theta):
        """Freezes the joints ``locked`` (J,) at ``theta``; the locked set only grows (a blocking fault persists)."""
        if self.locked is None or not np.array_equal(locked, self.locked):
            self.locked, self.free = locked.copy(), np.flatnonzero(~locked)
            model = pinocchio_arm(self.pin, self.f, locked, theta) if self.free.size else None
            self.reduced = None if model is None else (model, model.createData())

    def accelerations(self, th, om, tau):
        if self.locked is None:
            return self.pin.aba(self.model, self.data, th, om, tau)
        a = np.zeros_like(th)
        if self.reduced is not None:
            fr = self.free
            a[fr] = self.pin.aba(self.reduced[0], self.reduced[1], th[fr], om[fr], tau[fr])
        return a

    def step(self, th, om, u, dt, substeps: int):
        """One sample by RK4 sub-steps (the same integrator as jaxfdi's ``rigid_step``), the
        locked joints braked."""
        h = dt / substeps
        drive_u = self.k_u * u
        lk = self.locked
        if lk is not None and np.any(om[lk] != 0.0):  # brakes engaging: the free joints keep their momenta
            m = self.pin.crba(self.model, self.data, th)  # armature included
            m = np.triu(m) + np.triu(m, 1).T
            fr, stopped = self.free, np.flatnonzero(lk)
            engaged = np.zeros_like(om)
            engaged[fr] = om[fr] + np.linalg.solve(m[np.ix_(fr, fr)], m[np.ix_(fr, stopped)] @ om[stopped])
            om = engaged
        for _ in range(substeps):
            th0, om0 = th, (om if lk is None else np.where(lk, 0.0, om))
            acc_th, acc_om = np.zeros_like(th), np.zeros_like(th)
            k_th = k_om = np.zeros_like(th)
            for node, weight in zip(RK4_NODES, RK4_WEIGHTS):
                ths, oms = th0 + node * h * k_th, om0 + node * h * k_om
                tau = drive_u - self.k_w * oms - (self.viscous * oms + self.coulomb * np.tanh(oms / self.width))
                a = self.accelerations(ths, oms, tau)
                acc_th, acc_om = acc_th + weight * oms, acc_om + weight * a
                k_th, k_om = oms, a
            th, om = th0 + h * acc_th, om0 + h * acc_om
            if lk is not None:
                th, om = np.where(lk, th0, th), np.where(lk, 0.0, om)
        return th, om


def simulate_pinocchio(inp: dict, n_steps: int, indices=None, record: bool = False) -> dict:
    """Runs the scenarios ``indices`` (default all) of ``inp`` (``peer_inputs``) one after the
    other for ``n_steps`` samples, in float64, with pinocchio's ``aba``. Returns the arrays of
    ``simulate_numpy`` for those scenarios."""
    import pinocchio as pin

    B = len(inp["theta_start"])
    indices = np.arange(B) if indices is None else np.asarray(indices)
    dt, substeps = inp["dt"], inp["substeps"]
    kp, ki, umax, kr, kq, thr, ag = (inp[k] for k in ("kp", "ki", "u_max", "k_r", "k_i", "threshold", "effort_gain"))
    sm, pole, hold = inp["smoothing"], inp["effort_pole"], inp["hold"]
    kind = inp["model"][0]
    c0s, c3s, c4s, c5s = quintic(inp)
    outs = []
    for b in indices:
        arm = PinArm(pin, {k: v[b] for k, v in inp["plant"].items()})
        if kind == "rigid":
            model = PinArm(pin, inp["model"][1])
        else:
            ma, mb = inp["model"][1], inp["model"][2]
        c0, c3, c4, c5 = c0s[b], c3s[b], c4s[b], c5s[b]
        t0, dur, onset, fault = inp["move_start"][b], inp["move_duration"][b], inp["onset"][b], inp["fault"][b]
        th, om = c0.copy(), np.zeros_like(c0)
        thm, omm = th.copy(), np.zeros_like(th)
        z, q, res, eff, ysum = (np.zeros_like(th) for _ in range(5))
        count = np.zeros(th.shape, np.int64)
        alarm = np.full(th.shape, n_steps, np.int64)
        that = np.full(th.shape, np.nan)
        rec = np.empty((n_steps,) + th.shape) if record else None
        for n in range(n_steps):
            t = n * dt
            y = th
            if record:
                rec[n] = th
            s = min(max((t - t0) / dur, 0.0), 1.0)
            v = c0 + s * (s * (s * (c3 + s * (c4 + s * c5))))
            e = v - y
            unsat = kp * e + ki * z
            u = np.clip(unsat, -umax, umax)
            winding = ((unsat > umax) & (e > 0)) | ((unsat < -umax) & (e < 0))
            z = z + np.where(winding, 0.0, dt * e)
            xc1 = kr * (y - thm) + kq * q
            k = fault if t >= onset else np.zeros_like(fault)
            locked = k >= 1
            if locked.any():
                arm.lock(locked, th)
            th_f, om_f = arm.step(th, om, u, dt, substeps)
            th_n, om = (1 - k) * th_f + k * th, (1 - k) * om_f
            vm = u + xc1
            q_n = q + dt * (y - thm)
            if kind == "rigid":
                thm, omm = model.step(thm, omm, vm, dt, inp["model"][2])
            else:
                thm, omm = mb[:, 0] * vm + ma[:, 0, 0] * thm + ma[:, 0, 1] * omm, mb[:, 1] * vm + ma[:, 1, 0] * thm + ma[:, 1, 1] * omm
            q = q_n
            res = sm * res + (1 - sm) * np.abs(xc1)
            eff = pole * eff + (1 - pole) * np.abs(u)
            over = res - ag * eff > thr
            count = np.where(over, count + 1, 0)
            ysum = np.where(over, ysum + y, 0.0)
            newly = (count >= hold) & (alarm == n_steps)
            alarm = np.where(newly, n, alarm)
            that = np.where(newly, ysum / np.maximum(count, 1), that)
            th = th_n
        outs.append(dict(final_theta=th, alarm_step=alarm, theta0_hat=that, **({"theta": rec} if record else {})))
    return {k: np.stack([o[k] for o in outs]) for k in outs[0]}
