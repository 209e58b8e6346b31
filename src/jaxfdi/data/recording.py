"""``Recording``: one logged run of a real (or another simulator's) arm on a uniform time grid,
built from named columns with their units; the sample-time checks and the resampling; batches
of recordings of different lengths padded to one with a mask.

Column names (``docs/recordings.md``): ``t``; ``u1..uJ`` (commands, V) and/or ``tau1..tauJ``
(joint torques, N m); ``y1..yJ`` (encoder readings, rad); optional ``xg, yg`` (gripper, m) and
``k1..kJ`` (known fault levels, in [0, 1]). A name may carry its unit in brackets (``t [ms]``,
``y2 [deg]``); values are converted to the base units above.
"""

from __future__ import annotations

import dataclasses
import re

import jax
import numpy as np

from jaxfdi._validation import check_positive
from jaxfdi.core.faults import fault_level
from jaxfdi.sim.records import Scenario, Trajectory

# the base unit of each kind of column and the factors of the other units accepted for it
UNITS = {
    "t": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9},
    "u": {"V": 1.0, "mV": 1e-3},
    "tau": {"N m": 1.0, "Nm": 1.0, "N*m": 1.0, "mN m": 1e-3},
    "y": {"rad": 1.0, "mrad": 1e-3, "deg": np.pi / 180},
    "xg": {"m": 1.0, "mm": 1e-3},
    "yg": {"m": 1.0, "mm": 1e-3},
    "k": {"1": 1.0},
}
PER_JOINT = ("u", "tau", "y", "k")
JITTER = 0.10  # largest |dt_i - median| / median that is resampled onto the uniform grid
GAP = 1.5  # a step longer than this many median sample times is a gap (refused)
UNIFORM = 1e-6  # below this relative jitter the samples already lie on the grid: kept as they are
# a sample this fraction of a step after a grid time is taken as at it by the zero-order hold:
# a float32 clock rounds times by up to 2.4e-4 of a 1 ms step at 4 s, which must not shift a
# command to the next grid time (true jitter is refused or resampled at up to JITTER)
HOLD_TOLERANCE = 1e-3
COLUMN = re.compile(r"^\s*([A-Za-z_]+?)(\d*)\s*(?:\[([^\]]*)\])?\s*$")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Recording:
    """One recording on a uniform grid (or, padded by ``pad_recordings``, a batch with a leading
    axis ``B`` on every array).

    Attributes:
      t: (N,) s, ``t_n = n dt`` from the first sample (the grid).
      y: (N, J) encoder readings in rad.
      u: (N, J) commands in V, or None.
      tau: (N, J) joint torques in N m, or None.
      x_g: (N, 2) gripper position in m, or None.
      fault: (N, J) known fault level of each joint per sample, in [0, 1] (0: healthy, 1:
        blocked), or None.
      mask: (N,) bool, True on recorded samples, False on the padding of a batch.
      start: () s, the first sample's time in the file's own clock.
      source: (static) the file it came from; a tuple of them for a batch.
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray | None
    tau: np.ndarray | None
    x_g: np.ndarray | None
    fault: np.ndarray | None
    mask: np.ndarray
    start: np.ndarray
    source: str | tuple = dataclasses.field(default="", metadata=dict(static=True))

    @property
    def n_joints(self) -> int:
        return int(np.shape(self.y)[-1])

    @property
    def dt(self) -> float:
        """The sample time in s."""
        t = np.asarray(self.t)
        return float(t[..., 1].reshape(-1)[0] - t[..., 0].reshape(-1)[0])


def parse_column(name: str, source: str) -> tuple[str, int | None, float]:
    """``(kind, joint index from 1 or None, factor to the base unit)`` of a column name such as
    ``"y2 [deg]"``; an unknown name or unit is a ``ValueError`` naming ``source``."""
    m = COLUMN.match(name)
    kind, index, unit = (m.group(1), m.group(2), m.group(3)) if m else (None, "", None)
    known = "t, u<j>, tau<j>, y<j>, xg, yg, k<j> (j = 1..J)"
    if kind not in UNITS or (kind in PER_JOINT) != bool(index) or (index and int(index) < 1):
        raise ValueError(f"{source}: unknown column {name!r}; the columns are {known}, each with an optional unit in brackets")
    units = UNITS[kind]
    unit = next(iter(units)) if unit is None or not unit.strip() else unit.strip()
    if unit not in units:
        raise ValueError(f"{source}: column {name!r} has unknown unit {unit!r}; {kind} takes {', '.join(units)}")
    return kind, int(index) if index else None, units[unit]


def joint_block(found: dict, kind: str, n_joints: int, source: str) -> np.ndarray | None:
    """The (N, J) block of per-joint columns ``kind1..kindJ`` (None when there is none);
    a missing one is a ``ValueError`` naming it."""
    cols = found.get(kind)
    if not cols:
        return None
    missing = [f"{kind}{j}" for j in range(1, n_joints + 1) if j not in cols]
    extra = sorted(j for j in cols if j > n_joints)
    if missing:
        raise ValueError(f"{source}: missing column {', '.join(missing)} (the encoder columns y1..y{n_joints} give {n_joints} joints)")
    if extra:
        raise ValueError(f"{source}: column {kind}{extra[0]} has no encoder column y{extra[0]} (the encoder columns give {n_joints} joints)")
    return np.stack([cols[j] for j in range(1, n_joints + 1)], axis=-1)


def group_columns(columns: dict, source: str) -> dict:
    """``{kind: array or {joint: array}}`` of named 1-D columns in base units, checked: known
    names and units, no duplicate, equal lengths, numbers that are finite."""
    found, seen, length = {}, {}, None
    for name, values in columns.items():
        kind, j, factor = parse_column(name, source)
        key = (kind, j)
        if key in seen:
            raise ValueError(f"{source}: columns {seen[key]!r} and {name!r} are the same column")
        seen[key] = name
        arr = np.asarray(values)
        if arr.ndim != 1 or arr.dtype.kind not in "biuf":
            raise ValueError(f"{source}: column {name!r} must be one number per sample, got {arr.dtype} of shape {arr.shape}")
        if length is not None and arr.shape[0] != length:
            raise ValueError(f"{source}: column {name!r} has {arr.shape[0]} samples, the others {length}")
        length = arr.shape[0]
        bad = ~np.isfinite(arr.astype(np.float64))
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ValueError(f"{source}: column {name!r} has {arr[i]} at sample {i} (counting from 0); every sample must be a finite number")
        arr = arr.astype(np.float64) * factor
        if j is None:
            found[kind] = arr
        else:
            found.setdefault(kind, {})[j] = arr
    return found


def from_columns(columns: dict, source: str, dt: float | None = None) -> Recording:
    """A ``Recording`` from named 1-D columns ``{name: (N,) array}`` (names and units as in the
    module docstring), on a uniform grid of step ``dt`` s (default: the mean sample time).

    Every check runs before anything is returned; each failure is a ``ValueError`` naming
    ``source`` and what is wrong (unknown or missing columns and units, NaN or inf, times not
    increasing, gaps, jitter beyond ``JITTER``, fault levels outside [0, 1])."""
    if not columns:
        raise ValueError(f"{source}: no columns (an empty file?)")
    found = group_columns(columns, source)
    for kind, what in (("t", "the sample times"), ("y", "the encoder readings y1..yJ")):
        if kind not in found:
            raise ValueError(f"{source}: missing column {'t' if kind == 't' else 'y1'} ({what})")
    n_joints = max(found["y"])
    y = joint_block(found, "y", n_joints, source)
    u, tau, fault = (joint_block(found, k, n_joints, source) for k in ("u", "tau", "k"))
    if u is None and tau is None:
        raise ValueError(f"{source}: missing command columns: u1..u{n_joints} (V) or tau1..tau{n_joints} (N m)")
    if ("xg" in found) != ("yg" in found):
        raise ValueError(f"{source}: missing column {'yg' if 'xg' in found else 'xg'} (the gripper needs both xg and yg)")
    x_g = np.stack([found["xg"], found["yg"]], axis=-1) if "xg" in found else None
    if fault is not None and (np.any(fault < 0) or np.any(fault > 1)):
        i, j = np.argwhere((fault < 0) | (fault > 1))[0]
        raise ValueError(f"{source}: fault level k{j + 1} = {fault[i, j]:g} at sample {i} is outside [0, 1]")
    t = found["t"]
    grid, step = time_grid(t, source, dt)
    held = [hold(t, grid, v) for v in (u, tau, fault)]  # commands are held between samples
    smooth = [interpolate(t, grid, v) for v in (y, x_g)]  # angles and positions move between them
    return Recording(
        t=np.arange(len(grid)) * step,
        y=smooth[0],
        u=held[0],
        tau=held[1],
        x_g=smooth[1],
        fault=held[2],
        mask=np.ones(len(grid), bool),
        start=np.asarray(t[0]),
        source=str(source),
    )


def time_grid(t: np.ndarray, source: str, dt: float | None = None) -> tuple[np.ndarray, float]:
    """The uniform grid ``(times (M,) s in the file's clock, step s)`` for sample times ``t (N,)``.

    Times must increase strictly (a repeated or earlier time is refused, with its sample), with
    no step longer than ``GAP`` median steps (a gap: refused, with where it is) and every step
    within ``JITTER`` of the median (else refused: too irregular to resample). Times already
    uniform to ``UNIFORM`` are kept; others become the grid ``t_0 + n dt`` over the recording.
    ``dt`` (s, default: the mean step) must lie within ``JITTER`` of the median step: the
    recording's own rate."""
    if t.shape[0] < 2:
        raise ValueError(f"{source}: {t.shape[0]} sample(s); a recording needs at least 2 to have a sample time")
    d = np.diff(t)
    back = d <= 0
    if np.any(back):
        i = int(np.argmax(back)) + 1
        what = "repeats" if d[i - 1] == 0 else "goes back from"
        raise ValueError(f"{source}: time {what} {t[i - 1]:.9g} s at sample {i} (t = {t[i]:.9g} s); times must increase strictly")
    med = float(np.median(d))
    long = d > GAP * med
    if np.any(long):
        i = int(np.argmax(long))
        raise ValueError(
            f"{source}: a gap of {d[i]:.6g} s ({d[i] / med:.3g} sample times of {med:.6g} s) between samples {i} and {i + 1} "
            f"(t = {t[i]:.9g} s to {t[i + 1]:.9g} s); split the recording there"
        )
    jitter = np.abs(d - med) / med
    if np.max(jitter) > JITTER:
        i = int(np.argmax(jitter))
        raise ValueError(
            f"{source}: sample times too irregular to resample: step {d[i]:.6g} s at sample {i + 1} (t = {t[i + 1]:.9g} s) is "
            f"{100 * jitter[i]:.3g} % off the median {med:.6g} s (at most {100 * JITTER:g} %)"
        )
    if dt is not None and not abs(check_positive("dt (the grid step, s)", dt) - med) <= JITTER * med:
        raise ValueError(f"{source}: recorded every {med:.6g} s; dt = {float(dt):.6g} s is not its sample time (within {100 * JITTER:g} %)")
    mean = float(t[-1] - t[0]) / (t.shape[0] - 1)
    uniform = np.max(jitter) <= UNIFORM
    # the mean step is the recording's average rate; the median of rounded times is biased
    # (float32 times at 1 ms have steps of 0.99993 or 1.00017 ms, their median 0.999987 ms)
    step = float(dt) if dt is not None else mean
    if uniform and abs(step - mean) <= UNIFORM * mean:
        return t, step  # already on the grid: the samples as they are
    count = int(np.floor((t[-1] - t[0]) / step + UNIFORM)) + 1
    return t[0] + np.arange(count) * step, step


def hold(t: np.ndarray, grid: np.ndarray, values: np.ndarray | None) -> np.ndarray | None:
    """``values (N, ...)`` at ``t`` sampled on ``grid`` by zero-order hold: the latest sample at
    or before each grid time (a command holds until the next one)."""
    if values is None or grid is t:
        return values
    tol = HOLD_TOLERANCE * (grid[1] - grid[0])  # a grid time equal to a sample time up to rounding takes that sample
    idx = np.clip(np.searchsorted(t, grid + tol, side="right") - 1, 0, t.shape[0] - 1)
    return values[idx]


def interpolate(t: np.ndarray, grid: np.ndarray, values: np.ndarray | None) -> np.ndarray | None:
    """``values (N, C)`` at ``t`` linearly interpolated onto ``grid``."""
    if values is None or grid is t:
        return values
    return np.stack([np.interp(grid, t, values[:, c]) for c in range(values.shape[1])], axis=-1)


OPTIONAL = ("u", "tau", "x_g", "fault")


def pad_recordings(recordings) -> Recording:
    """One batch of recordings of different lengths: every array padded to the longest,
    ``(B, N_max, ...)``, with ``mask (B, N_max)`` False on the padding (which repeats each
    recording's last sample, so no model sees a jump or a NaN there) and ``source`` the tuple
    of their files. They must share the joint count, the sample time (to ``UNIFORM``) and
    which optional signals they have (a ``ValueError`` names the odd one out)."""
    recordings = list(recordings)
    if not recordings:
        raise ValueError("pad_recordings: no recordings")
    first = recordings[0]
    for rec in recordings:
        if np.ndim(rec.t) != 1:
            raise ValueError(f"{rec.source}: already a batch; pad single recordings")
        if rec.n_joints != first.n_joints:
            raise ValueError(f"{rec.source}: {rec.n_joints} joints, but {first.source} has {first.n_joints}; a batch needs one joint count")
        if abs(rec.dt - first.dt) > UNIFORM * first.dt:
            raise ValueError(f"{rec.source}: sampled every {rec.dt:.9g} s, but {first.source} every {first.dt:.9g} s; load both with one dt")
        for name in OPTIONAL:
            if (getattr(rec, name) is None) != (getattr(first, name) is None):
                has, lacks = (rec, first) if getattr(first, name) is None else (first, rec)
                raise ValueError(f"{lacks.source}: has no {name}, but {has.source} has; a batch needs the same signals in every recording")
    n_max = max(len(r.t) for r in recordings)

    def pad(x):
        x = np.asarray(x)
        return np.concatenate([x, np.repeat(x[-1:], n_max - len(x), axis=0)]) if len(x) < n_max else x

    stack = lambda name: None if getattr(first, name) is None else np.stack([pad(getattr(r, name)) for r in recordings])  # noqa: E731
    return Recording(
        t=np.broadcast_to(np.arange(n_max) * first.dt, (len(recordings), n_max)).copy(),
        y=stack("y"),
        u=stack("u"),
        tau=stack("tau"),
        x_g=stack("x_g"),
        fault=stack("fault"),
        mask=np.stack([np.arange(n_max) < len(r.t) for r in recordings]),
        start=np.asarray([r.start for r in recordings], np.float64),
        source=tuple(r.source for r in recordings),
    )


def recording_columns(rec: Recording) -> dict:
    """The named columns ``{name: (N,) array}`` of one recording in base units (``t, u1..uJ,
    tau1..tauJ, y1..yJ, xg, yg, k1..kJ``, those it has): what ``from_columns`` reads back, for
    ``jaxfdi.io.save_csv`` or ``save_npz`` (atomic writes)."""
    if np.ndim(rec.t) != 1:
        raise ValueError("recording_columns: one recording, not a batch")
    keep = np.asarray(rec.mask, bool)
    cols = {"t": np.asarray(rec.start) + np.asarray(rec.t)[keep]}
    for kind, block in (("u", rec.u), ("tau", rec.tau), ("y", rec.y)):
        if block is not None:
            cols |= {f"{kind}{j + 1}": np.asarray(block)[keep, j] for j in range(rec.n_joints)}
    if rec.x_g is not None:
        cols |= {"xg": np.asarray(rec.x_g)[keep, 0], "yg": np.asarray(rec.x_g)[keep, 1]}
    if rec.fault is not None:
        cols |= {f"k{j + 1}": np.asarray(rec.fault)[keep, j] for j in range(rec.n_joints)}
    return cols


def from_trajectory(traj: Trajectory, scenarios: Scenario | None = None, source: str = "simulated") -> list[Recording]:
    """The recordings a logger would have written of ``simulate(..., record=True)``'s runs:
    per scenario the commands ``u``, the encoder readings ``y`` (``measured``) and the gripper
    ``X_g``, with the fault levels of ``scenarios (B, ...)`` as labels when given; sources
    ``"{source}[b]"``."""
    t = np.asarray(traj.t, np.float64)
    batch = np.shape(traj.u)[0]
    out = []
    for b in range(batch):
        fault = None
        if scenarios is not None:
            row = jax.tree_util.tree_map(lambda x, b=b: np.asarray(x)[b] if np.ndim(x) else np.asarray(x), scenarios)
            start = np.asarray(row.onset, np.float64) + np.asarray(row.stagger, np.float64)
            per_joint = [np.asarray(v, np.float64)[None] for v in (row.fault, start, row.clear, row.ramp)]
            fault = np.asarray(fault_level(per_joint[0], t[:, None], *per_joint[1:]), np.float64)  # (N, J)
        out.append(
            Recording(
                t=t - t[0],
                y=np.asarray(traj.measured[b], np.float64),
                u=np.asarray(traj.u[b], np.float64),
                tau=None,
                x_g=np.asarray(traj.gripper[b], np.float64),
                fault=fault,
                mask=np.ones(t.shape[0], bool),
                start=np.asarray(t[0]),
                source=f"{source}[{b}]",
            )
        )
    return out
