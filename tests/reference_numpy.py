"""An independent plain-numpy implementation of the model (README, "The model"), written
from the equations (not from jaxfdi's code): a loop over samples, vectorised over scenarios.

The tests compare jaxfdi's recorded trajectories and metrics with it; the benchmark uses it
as the "vectorised numpy batch of the same model".
"""

from __future__ import annotations

import numpy as np

M1, M2, GOLDEN = np.uint32(0x21F0AAAD), np.uint32(0x735A2D97), np.uint32(0x9E3779B9)


def hash32(x):
    x = x ^ (x >> np.uint32(16))
    x = x * M1
    x = x ^ (x >> np.uint32(15))
    x = x * M2
    return x ^ (x >> np.uint32(15))


def gaussian(keys, n, first_channel, count, dtype):
    with np.errstate(over="ignore"):
        return _gaussian(keys, n, first_channel, count, dtype)


def _gaussian(keys, n, first_channel, count, dtype):
    out = []
    for c in range(first_channel, first_channel + count):
        base = hash32(keys + np.uint32(n) * GOLDEN)
        u1 = ((hash32(base + np.uint32(2 * c) * M2) >> np.uint32(8)).astype(dtype) + dtype(0.5)) * dtype(2.0**-24)
        u2 = ((hash32(base + np.uint32(2 * c + 1) * M2) >> np.uint32(8)).astype(dtype) + dtype(0.5)) * dtype(2.0**-24)
        out.append(np.sqrt(dtype(-2.0) * np.log(u1)) * np.cos(dtype(2 * np.pi) * (u2 - dtype(0.5))))
    return np.stack(out, axis=-1)


def simulate_numpy(
    s,
    lengths,
    dt,
    kp,
    ki,
    umax,
    kr,
    kint,
    model_a,
    model_b,
    h,
    hold,
    n_steps,
    dtype=np.float64,
    record=True,
    effort_gain=0.0,
    effort_pole=0.98,
    drive_level=1.0,
):
    """Runs a batch; ``s`` has numpy arrays theta_start (B,J), theta_goal, move_start (B,),
    move_duration, fault (B,J), onset (B,), plant_a (B,J,2,2), plant_b (B,J,2), encoder_noise (B,),
    seed (B,). Returns dict of trajectories (B, N, J) (when ``record``) and the streamed
    per-scenario quantities of DESIGN.md (alarm steps, blocking positions true and estimated,
    excitation, k_hat, peak healthy statistic, joint travel, final angles). The statistic is
    ``|x_c1| - a e`` with ``e`` the low-passed ``|u|`` (adaptive threshold ``h + a e``).

    Optional keys of ``s`` add the fuller fault model of section 5: ``stagger``, ``clear``,
    ``ramp`` (B,J) (a joint's fault is on from ``onset + stagger`` until ``clear``, its level
    ``k min(1, (t - start) / ramp)``), ``mix`` (B,) (eq. 10: the actuator runs free and the
    joint shows ``(1 - k) theta + k theta_0``), and the encoder faults ``enc_onset``,
    ``enc_bias``, ``enc_drift``, ``enc_stuck`` (B,J) (from its onset the reading is
    ``theta + bias + drift (t - onset)``, or frozen at the true angle of the onset sample)."""
    f = lambda x: np.asarray(x, dtype)  # noqa: E731
    th0, goal = f(s["theta_start"]), f(s["theta_goal"])
    B, J = th0.shape
    pa, pb, ma, mb = f(s["plant_a"]), f(s["plant_b"]), f(model_a), f(model_b)
    kp, ki, umax, kr, kint, h, dt = f(kp), f(ki), f(umax), f(kr), f(kint), f(h), f(dt)
    onset, k, enc = f(s["onset"]), f(s["fault"]), f(s["encoder_noise"])
    t0, T = f(s["move_start"]), f(s["move_duration"])
    keys = hash32(np.asarray(s["seed"], np.uint32) ^ GOLDEN)
    zero = np.zeros((B, J))
    start = onset[:, None] + f(s.get("stagger", zero))
    clear = f(s.get("clear", np.full((B, J), np.inf)))
    ramp = f(s.get("ramp", zero))
    mix = np.asarray(s.get("mix", np.zeros(B, bool)))[:, None]
    e_on = f(s.get("enc_onset", np.full((B, J), np.inf)))
    e_bias, e_drift = f(s.get("enc_bias", zero)), f(s.get("enc_drift", zero))
    e_stuck = np.asarray(s.get("enc_stuck", np.zeros((B, J), bool)))
    held = th0.copy()
    held_set = np.zeros((B, J), bool)
    enc_faulty = (e_bias != 0) | (e_drift != 0) | e_stuck
    # without the optional keys the loop is the lean one (the benchmark's numpy peer)
    extended = any(key in s for key in ("stagger", "clear", "ramp", "mix", "enc_onset"))

    def reading(t, th_r):
        nonlocal held
        first = (t >= e_on) & ~held_set
        held = np.where(first, th_r, held)
        held_set[...] |= first
        with np.errstate(invalid="ignore"):
            value = np.where(e_stuck, held, th_r + e_bias + e_drift * (t - e_on))
        return np.where(t >= e_on, value, th_r)

    th_r = th0.copy()  # the joint output (differs from the actuator angle th under the mix reading)
    th, om = th0.copy(), np.zeros_like(th0)
    thm, omm = th0.copy(), np.zeros_like(th0)
    z, q = np.zeros_like(th0), np.zeros_like(th0)
    count = np.zeros((B, J), np.int64)
    alarm_step = np.full((B, J), n_steps)
    y_sum = np.zeros_like(th0)
    theta0_hat = np.full_like(th0, np.nan)
    theta_block = np.full_like(th0, np.nan)
    onset_step = np.full((B, J), n_steps)
    signature = np.full_like(th0, -np.inf)
    noise_peak = np.zeros_like(th0)
    thc, omc, qc = th0.copy(), np.zeros_like(th0), np.zeros_like(th0)  # noise-free observer twin
    effort = np.zeros_like(th0)
    a, lam = f(effort_gain), f(effort_pole)
    num, den, peak, motion = (np.zeros_like(th0) for _ in range(4))
    rec = {name: [] for name in ("setpoint", "theta", "measured", "theta_model", "u", "x_c1")}
    for n in range(n_steps):
        t = dtype(n) * dt
        clean = reading(t, th_r) if extended else th_r
        y = clean + enc[:, None] * gaussian(keys, n, 0, J, dtype)
        tau = np.clip((t - t0) / T, 0, 1)[:, None]
        v = th0 + (goal - th0) * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
        e = v - y
        raw = kp * e + ki * z
        u = np.clip(raw, -umax, umax)
        hold_int = ((raw > umax) & (e > 0)) | ((raw < -umax) & (e < 0))
        z = z + np.where(hold_int, 0, dt * e)
        xc1 = kr * (y - thm) + kint * q
        q = q + dt * (y - thm)
        if record:
            for name, val in zip(rec, (v, th_r, y, thm, u, xc1)):
                rec[name].append(val.copy())
        active = t >= start
        first = active & (onset_step == n_steps)
        onset_step = np.where(first, n, onset_step)
        theta_block = np.where(first, th_r, theta_block)
        driven = active & (np.abs(u) >= drive_level)
        num += np.where(driven, -xc1 * u, 0)
        den += np.where(driven, u * u, 0)
        th_prev = th_r
        if extended:
            with np.errstate(invalid="ignore", divide="ignore"):
                level = np.where(ramp > 0, np.clip((t - start) / ramp, 0, 1), 1.0)
            kk = np.where(active & (t < clear), k * level, 0)
            kp_ = np.where(mix, 0.0, kk)  # the mix reading leaves the actuator free
        else:
            kk = kp_ = np.where(active, k, 0)
        th_free = pa[..., 0, 0] * th + pa[..., 0, 1] * om + pb[..., 0] * u
        om_free = pa[..., 1, 0] * th + pa[..., 1, 1] * om + pb[..., 1] * u
        th, om = (1 - kp_) * th_free + kp_ * th, (1 - kp_) * om_free
        th_r = np.where(mix & (kk > 0), (1 - kk) * th + kk * theta_block, th) if extended else th
        um = u + xc1
        thm, omm = (
            ma[:, 0, 0] * thm + ma[:, 0, 1] * omm + mb[:, 0] * um,
            ma[:, 1, 0] * thm + ma[:, 1, 1] * omm + mb[:, 1] * um,
        )
        motion += np.abs(th_r - th_prev)
        effort = lam * effort + (1 - lam) * np.abs(u)
        stat = np.abs(xc1) - a * effort
        # the fault signature: the statistic of a noise-free twin (true angles, same commands)
        xc1c = kr * (clean - thc) + kint * qc
        qc = qc + dt * (clean - thc)
        umc = u + xc1c
        thc, omc = ma[:, 0, 0] * thc + ma[:, 0, 1] * omc + mb[:, 0] * umc, ma[:, 1, 0] * thc + ma[:, 1, 1] * omc + mb[:, 1] * umc
        faulty_now = ((kk > 0) | (enc_faulty & (t >= e_on))) if extended else kk > 0
        signature = np.maximum(signature, np.where(faulty_now, np.abs(xc1c) - a * effort, -np.inf))
        noise_peak = np.maximum(noise_peak, np.where(faulty_now, np.abs(xc1 - xc1c), 0))
        over = stat > h
        count = np.where(over, count + 1, 0)
        y_sum = np.where(over, y_sum + y, 0)
        newly = (count >= hold) & (alarm_step == n_steps)
        theta0_hat = np.where(newly, y_sum / np.maximum(count, 1), theta0_hat)
        alarm_step = np.where(newly, n, alarm_step)
        healthy = ~faulty_now
        peak = np.maximum(peak, np.where(healthy, stat, 0))
    out = {name: np.stack(vals, axis=1) for name, vals in rec.items()} if record else {}
    faulty = ((k > 0) & (onset_step < n_steps)) | (enc_faulty & (e_on < dtype(n_steps) * dt))
    out.update(
        excited=(signature > h) & faulty,
        undetectable=faulty.any(1) & np.all(~faulty | (signature + noise_peak < h), 1),
        alarm_step=alarm_step,
        final_theta=th_r,
        theta0_hat=theta0_hat,
        theta_block=theta_block,
        onset_step=onset_step,
        signature_peak=signature,
        noise_peak=noise_peak,
        k_hat=np.where(den > 0, num / np.where(den > 0, den, 1), np.nan),
        peak_healthy_stat=peak,
        joint_motion=motion,
    )
    return out


def scenario_inputs(sc, extended: bool = False) -> dict:
    """The ``s`` dict of ``simulate_numpy`` from a jaxfdi ``Scenario`` batch on the servo plant
    (attribute reads only); ``extended`` adds the fuller fault model's keys."""
    s = dict(
        theta_start=sc.theta_start,
        theta_goal=sc.theta_goal,
        move_start=sc.move_start,
        move_duration=sc.move_duration,
        fault=sc.fault,
        onset=sc.onset,
        plant_a=sc.plant.a,
        plant_b=sc.plant.b,
        encoder_noise=sc.encoder_noise,
        seed=sc.seed,
    )
    if extended:
        sf = sc.sensor
        s |= dict(stagger=sc.stagger, clear=sc.clear, ramp=sc.ramp, mix=sc.mix, enc_onset=sf.onset, enc_bias=sf.bias, enc_drift=sf.drift, enc_stuck=sf.stuck)
    return s
