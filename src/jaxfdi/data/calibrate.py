"""Detection thresholds calibrated on a real arm's fault-free recordings: each joint's threshold
at the largest healthy window peak of the detection statistic that ``replay`` computes on them,
the rule ``jaxfdi.tuning.calibrate_thresholds`` and ``window_peaks`` apply to simulated runs.

A joint alarms once its statistic ``s`` exceeds ``h`` on ``hold`` consecutive samples
(``jaxfdi.core.detection``), i.e. once the minimum of ``s`` over the last ``hold`` samples
exceeds ``h``. The peak over a recording of that window minimum, ``c = max_n min(s_{n-m+1..n})``
over the windows of ``m = hold`` recorded samples, is the smallest ``h`` at which the recording
would raise an alarm on that joint: a threshold at the largest ``c`` of the calibration
recordings raises none on any of them (the comparison is strict), and a new fault-free
recording exceeds it with a probability of about ``1 / (R + 1)`` per joint for ``R``
exchangeable calibration recordings.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import check_positive_int
from jaxfdi.data.recording import Recording, pad_recordings
from jaxfdi.data.replay import replay
from jaxfdi.sim.params import SimParams, check_params


def calibration_batch(recordings, n_joints: int) -> Recording:
    """The calibration recordings as one padded batch, checked: at least one, ``n_joints``
    joints, fault labels (where recorded) all 0 on the recorded samples. ``ValueError`` naming
    the field and the recording otherwise."""
    if isinstance(recordings, Recording):
        rec = pad_recordings([recordings]) if np.ndim(recordings.t) == 1 else recordings
    else:
        recordings = list(recordings)
        if not recordings:
            raise ValueError("recordings: no fault-free recordings to calibrate the thresholds on")
        rec = pad_recordings(recordings)
    if np.shape(rec.y)[0] == 0:
        raise ValueError("recordings: no fault-free recordings to calibrate the thresholds on")
    if rec.n_joints != n_joints:
        raise ValueError(f"recordings.y: {rec.n_joints} joints (y1..y{rec.n_joints}), but params.detector.threshold has {n_joints}")
    if rec.fault is not None:
        faulty = (np.asarray(rec.fault) > 0) & np.asarray(rec.mask, bool)[..., None]
        if np.any(faulty):
            b, n, j = (int(i) for i in np.argwhere(faulty)[0])
            raise ValueError(
                f"{rec.source[b]}: recordings.fault labels joint {j + 1} faulty (k{j + 1} = {float(np.asarray(rec.fault)[b, n, j]):g}) "
                f"from sample {n}; thresholds are calibrated on fault-free recordings only"
            )
    return rec


def window_peaks_of(stat, mask, hold: int) -> np.ndarray:
    """Per recording and joint the peak window minimum ``max_n min(s_{n-hold+1..n})`` (B, J), in
    the statistic's unit, over the windows of ``hold`` samples that ``mask (B, N)`` marks as
    recorded, of the statistic ``stat (B, N, J)`` (``Replay.stat``); ``-inf`` for a recording
    shorter than ``hold``. The padding of a batch is at each recording's end: a window is
    recorded when its last sample is."""
    stat = np.asarray(stat, np.float64)
    mask = np.asarray(mask, bool)
    b_count, n_steps, n_joints = stat.shape
    if n_steps < hold:
        return np.full((b_count, n_joints), -np.inf)
    windows = np.lib.stride_tricks.sliding_window_view(stat, hold, axis=1).min(-1)  # (B, N - hold + 1, J), window ending at n
    valid = mask[:, hold - 1 :]
    return np.where(valid[..., None], windows, -np.inf).max(1)


def recording_peaks(recordings, params: SimParams, *, dtype=jnp.float32, chunk: int = 1024) -> np.ndarray:
    """The peak window minimum (B, J) of the detection statistic (V for the residual
    generators' voltages) of each fault-free recording under ``params`` (``replay`` in
    ``dtype``; the recordings checked as by ``calibrate_on_recordings``). A list is replayed in
    batches of ``chunk`` recordings (memory), the last one filled up with copies of its first
    recording so every batch runs the same program (a copy repeats a peak, never a new one)."""
    check_params(params)
    n_joints = int(np.shape(params.detector.threshold)[-1])
    hold = int(np.asarray(params.detector.hold))
    chunk = check_positive_int("chunk (recordings per replay)", chunk)

    def peaks_of(part) -> np.ndarray:
        out = replay(calibration_batch(part, n_joints), params, dtype=dtype)
        return window_peaks_of(out.stat, out.mask, hold)

    if isinstance(recordings, Recording):
        return peaks_of(recordings)
    recordings = list(recordings)
    if not recordings:
        raise ValueError("recordings: no fault-free recordings to calibrate the thresholds on")
    size = min(chunk, len(recordings))
    peaks = []
    for lo in range(0, len(recordings), size):
        part = recordings[lo : lo + size]
        peaks.append(peaks_of(part + [part[0]] * (size - len(part)))[: len(part)])
    return np.concatenate(peaks)


def calibrate_on_recordings(recordings, params: SimParams, *, dtype=jnp.float32, chunk: int = 1024) -> SimParams:
    """``params`` with each joint's ``detector.threshold`` at the largest peak window minimum of
    the detection statistic over the fault-free ``recordings`` (the module docstring), replayed
    in ``dtype`` (use the same dtype for the recordings the thresholds will watch: the peaks are
    that program's numbers), ``chunk`` recordings at a time (``recording_peaks``).

    Args:
      recordings: a ``Recording``, a padded batch or a list of them, all fault-free: fault labels,
        where recorded, 0 everywhere (a recording without labels is taken as fault-free). They
        need the commands ``u`` and ``params``' sample time and joint count (``replay``).
      params: the FDI structure (generator, model, the detector's ``hold``, ``effort_gain``).
    Returns:
      ``SimParams`` equal to ``params`` but for ``detector.threshold`` (J,) in the statistic's
      unit, float64; a joint whose statistic never rose above 0 gets the smallest positive
      normal float of ``dtype`` (every positive threshold is then quiet on the recordings).

    Raises:
      ValueError: naming the field: no recordings; a recording whose fault labels mark a faulty
        joint; a joint count other than ``params``'; what ``replay`` refuses (no commands, another
        sample time); a ``chunk`` < 1.
    """
    peaks = recording_peaks(recordings, params, dtype=dtype, chunk=chunk)
    floor = float(np.finfo(np.dtype(dtype)).tiny)
    threshold = np.maximum(peaks.max(0), floor)
    return dataclasses.replace(params, detector=dataclasses.replace(params.detector, threshold=threshold.astype(np.float64)))
