"""``jaxfdi.data.recording``: columns with units to a ``Recording`` on a uniform grid, the
sample-time checks, resampling against hand-computed references, padding into a batch."""

import numpy as np
import pytest

from jaxfdi.data import JITTER, Recording, from_columns, pad_recordings, recording_columns, time_grid

DT = 0.001


def columns(n=50, joints=2, t=None, **extra):
    """Plain columns: ``y_j = 0.1 j + 2 t``, ``u_j = j + n`` (the sample index), ``tau`` none."""
    t = np.arange(n) * DT if t is None else t
    cols = {"t": t}
    cols |= {f"u{j}": j + np.arange(len(t), dtype=float) for j in range(1, joints + 1)}
    cols |= {f"y{j}": 0.1 * j + 2.0 * t for j in range(1, joints + 1)}
    return cols | extra


def test_units_in_brackets_are_converted_to_the_base_units():
    n = 5
    cols = {
        "t [ms]": np.arange(n) * 2.0,
        "u1 [mV]": np.full(n, 1500.0),
        "tau1 [N m]": np.full(n, 0.25),
        "y1 [deg]": np.full(n, 90.0),
        "xg [mm]": np.full(n, 120.0),
        "yg": np.full(n, -0.5),
        "k1": np.r_[0, 0, 1, 1, 1.0],
    }
    rec = from_columns(cols, "log.csv")
    assert rec.dt == pytest.approx(2e-3, rel=1e-12) and rec.n_joints == 1
    np.testing.assert_allclose(rec.t, np.arange(n) * 2e-3, rtol=1e-12)
    np.testing.assert_allclose(rec.u[:, 0], 1.5)
    np.testing.assert_allclose(rec.tau[:, 0], 0.25)
    np.testing.assert_allclose(rec.y[:, 0], np.pi / 2)
    np.testing.assert_allclose(rec.x_g, np.tile([0.12, -0.5], (n, 1)))
    np.testing.assert_array_equal(rec.fault[:, 0], [0, 0, 1, 1, 1])
    assert rec.mask.all() and rec.source == "log.csv"


def test_uniform_samples_are_kept_as_they_are():
    cols = columns(start := 10)
    cols["t"] = cols["t"] + 7.25  # the file's own clock
    rec = from_columns(cols, "a")
    assert float(rec.start) == 7.25 and len(rec.t) == start
    np.testing.assert_array_equal(rec.u[:, 1], cols["u2"])  # bit for bit: nothing interpolated
    np.testing.assert_array_equal(rec.y[:, 0], cols["y1"])


def test_small_jitter_is_resampled_commands_held_angles_interpolated():
    rng = np.random.default_rng(0)
    n = 200
    t = np.arange(n) * DT + rng.uniform(-0.04, 0.04, n) * DT  # |dt_i - median| <= 8 % < 10 %
    cols = columns(t=t)
    rec = from_columns(cols, "jittery")
    step = float(t[-1] - t[0]) / (n - 1)  # the mean step: the recording's average rate
    assert rec.dt == pytest.approx(step, rel=1e-12)
    grid = t[0] + np.arange(len(rec.t)) * step
    assert grid[-1] <= t[-1] + 1e-12 and grid[-1] + step > t[-1]
    # angles linear in t: interpolation reproduces them exactly
    np.testing.assert_allclose(rec.y[:, 1], 0.2 + 2.0 * grid, rtol=0, atol=1e-12)
    # commands: the latest sample at or before each grid time (u1 = 1 + sample index)
    latest = np.array([max(i for i in range(n) if t[i] <= g + 1e-3 * step) for g in grid])
    np.testing.assert_array_equal(rec.u[:, 0], 1.0 + latest)


@pytest.mark.parametrize("dt", [None, DT])
def test_float32_times_shift_no_command(dt):
    # a logger's float32 clock: 3 s at 1 ms, steps of 0.99993 or 1.00017 ms; every command and
    # label stays at its own sample (before: 2999 of 3000 one sample late)
    n = 3000
    t = (np.arange(n) * DT).astype(np.float32).astype(np.float64)
    rec = from_columns(columns(n=n, t=t, k1=(np.arange(n) >= 1500).astype(float), k2=np.zeros(n)), "float32.csv", dt=dt)
    assert len(rec.t) == n and rec.dt == pytest.approx(DT, rel=1e-6)
    np.testing.assert_array_equal(rec.u[:, 0], 1.0 + np.arange(n))
    np.testing.assert_array_equal(rec.fault[:, 0], (np.arange(n) >= 1500).astype(float))


def test_a_given_dt_must_be_the_recordings_own_rate():
    rec = from_columns(columns(), "a", dt=DT * 1.05)
    assert rec.dt == pytest.approx(DT * 1.05)
    with pytest.raises(ValueError, match=r"a: recorded every 0\.001 s; dt = 0\.002 s is not its sample time"):
        from_columns(columns(), "a", dt=2 * DT)
    with pytest.raises(ValueError, match=r"dt \(the grid step, s\) must be a finite number > 0, got -0.001"):
        from_columns(columns(), "a", dt=-DT)


@pytest.mark.parametrize(
    "times, message",
    [
        ([0, 1, 2, 2, 3], r"time repeats 0\.002 s at sample 3"),
        ([0, 1, 2, 1.5, 3], r"time goes back from 0\.002 s at sample 3 \(t = 0\.0015 s\)"),
        ([0, 1, 2, 3, 6, 7], r"a gap of 0\.003 s \(3 sample times of 0\.001 s\) between samples 3 and 4 \(t = 0\.003 s to 0\.006 s\)"),
        ([0, 1, 2, 3.3, 4.3, 5.3], r"sample times too irregular to resample: step 0\.0013 s at sample 3 .* 30 % off the median 0\.001 s \(at most 10 %\)"),
        ([0], r"1 sample\(s\); a recording needs at least 2"),
    ],
)
def test_bad_sample_times_say_where(times, message):
    t = np.asarray(times, float) * DT
    with pytest.raises(ValueError, match=message):
        time_grid(t, "run7.csv")
    with pytest.raises(ValueError, match="^run7.csv: " + message):
        from_columns(columns(t=t), "run7.csv")


def test_the_jitter_bound_is_ten_percent_of_the_median():
    assert JITTER == 0.10
    ok = np.cumsum(np.r_[0, np.full(9, DT)])
    ok[5:] += 0.099 * DT
    time_grid(ok, "ok")
    ok[5:] += 0.002 * DT
    with pytest.raises(ValueError, match="too irregular"):
        time_grid(ok, "bad")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("column", ["t", "u2", "y1"])
def test_nan_or_inf_samples_are_refused_naming_column_and_sample(bad, column):
    cols = columns()
    cols[column] = cols[column].copy()
    cols[column][4] = bad
    with pytest.raises(ValueError, match=rf"^f.csv: column '{column}' has {bad} at sample 4 \(counting from 0\); every sample must be a finite number"):
        from_columns(cols, "f.csv")


@pytest.mark.parametrize(
    "drop, add, message",
    [
        ("t", {}, r"missing column t \(the sample times\)"),
        ("y1", {}, r"missing column y1 \(the encoder columns y1..y2 give 2 joints\)"),
        (("y1", "y2"), {}, r"missing column y1 \(the encoder readings"),
        ("u2", {}, r"missing column u2"),
        (("u1", "u2"), {}, r"missing command columns: u1..u2 \(V\) or tau1..tau2 \(N m\)"),
        (None, {"u3": np.zeros(50)}, r"column u3 has no encoder column y3"),
        (None, {"xg": np.zeros(50)}, r"missing column yg \(the gripper needs both xg and yg\)"),
        (None, {"k1": np.zeros(50)}, r"missing column k2"),
    ],
)
def test_missing_columns_are_named(drop, add, message):
    cols = columns(**add)
    for name in [drop] if isinstance(drop, str) else drop or ():
        del cols[name]
    with pytest.raises(ValueError, match="^m.csv: " + message):
        from_columns(cols, "m.csv")


@pytest.mark.parametrize(
    "name, message",
    [
        ("velocity1", r"unknown column 'velocity1'; the columns are t, u<j>, tau<j>, y<j>, xg, yg, k<j>"),
        ("y", r"unknown column 'y'"),
        ("y0", r"unknown column 'y0'"),
        ("t2", r"unknown column 't2'"),
        ("y1 [furlong]", r"column 'y1 \[furlong\]' has unknown unit 'furlong'; y takes rad, mrad, deg"),
        ("t [h]", r"column 't \[h\]' has unknown unit 'h'; t takes s, ms, us, ns"),
    ],
)
def test_unknown_column_names_and_units_are_refused(name, message):
    cols = columns()
    if name.startswith("y1") or name.startswith("t ["):
        del cols["y1" if name.startswith("y1") else "t"]
    cols[name] = np.zeros(50) if not name.startswith("t") else np.arange(50.0)
    with pytest.raises(ValueError, match="^u.csv: " + message):
        from_columns(cols, "u.csv")


def test_other_bad_columns():
    with pytest.raises(ValueError, match=r"^d: columns 'y1' and 'y1 \[rad\]' are the same column"):
        from_columns(columns() | {"y1 [rad]": np.zeros(50)}, "d")
    with pytest.raises(ValueError, match=r"column 'y2' has 49 samples, the others 50"):
        from_columns(columns() | {"y2": np.zeros(49)}, "d")
    with pytest.raises(ValueError, match=r"fault level k2 = 1.5 at sample 3 is outside \[0, 1\]"):
        k = np.zeros(50)
        k[3] = 1.5
        from_columns(columns() | {"k1": np.zeros(50), "k2": k}, "d")
    with pytest.raises(ValueError, match="d: no columns"):
        from_columns({}, "d")


def test_pad_recordings_masks_the_padding_and_holds_the_last_sample():
    a, b = from_columns(columns(30), "a"), from_columns(columns(50), "b")
    batch = pad_recordings([a, b])
    assert batch.source == ("a", "b") and batch.y.shape == (2, 50, 2) and batch.t.shape == (2, 50)
    np.testing.assert_array_equal(batch.mask.sum(axis=1), [30, 50])
    np.testing.assert_array_equal(batch.y[0, :30], a.y)
    np.testing.assert_array_equal(batch.y[0, 30:], np.broadcast_to(a.y[-1], (20, 2)))
    np.testing.assert_array_equal(batch.u[1], b.u)
    np.testing.assert_allclose(batch.t[0], np.arange(50) * DT)
    assert batch.tau is None and batch.n_joints == 2


def test_a_batch_needs_one_joint_count_rate_and_set_of_signals():
    a = from_columns(columns(), "a.csv")
    with pytest.raises(ValueError, match="^c.csv: 3 joints, but a.csv has 2; a batch needs one joint count"):
        pad_recordings([a, from_columns(columns(joints=3), "c.csv")])
    with pytest.raises(ValueError, match=r"^s.csv: sampled every 0\.002 s, but a.csv every 0\.001 s"):
        pad_recordings([a, from_columns(columns(t=np.arange(50) * 2 * DT), "s.csv")])
    grip = from_columns(columns(xg=np.zeros(50), yg=np.zeros(50)), "g.csv")
    with pytest.raises(ValueError, match="^a.csv: has no x_g, but g.csv has"):
        pad_recordings([grip, a])
    with pytest.raises(ValueError, match="no recordings"):
        pad_recordings([])


def test_recording_columns_read_back_to_the_same_recording():
    cols = columns(xg=np.linspace(0, 1, 50), yg=np.ones(50), k1=np.zeros(50), k2=np.r_[np.zeros(25), np.ones(25)])
    cols["t"] = cols["t"] + 3.0
    rec = from_columns(cols, "x")
    back = from_columns(recording_columns(rec), "x")
    for name in ("t", "y", "u", "x_g", "fault", "start"):
        np.testing.assert_allclose(getattr(back, name), getattr(rec, name), rtol=1e-15, atol=1e-15, err_msg=name)
    assert isinstance(back, Recording) and back.tau is None
