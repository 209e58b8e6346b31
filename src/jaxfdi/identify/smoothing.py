"""Velocities and accelerations of recorded angles by a smoothing differentiator: the
Savitzky-Golay filter (a polynomial of degree ``order`` fitted by least squares to the
``window`` samples around each one, its value and derivatives taken at the centre;
``scipy.signal.savgol_filter``).

Differencing encoder readings twice multiplies their noise by ``1 / dt^2`` (2e-4 rad at 1 kHz:
hundreds of rad/s^2); the local fit averages it over the window instead, at the price of a bias
on motion faster than the window. The recorded torques (or voltages) must then be seen through
the same low-pass as the accelerations ("parallel filtering"), or the model is asked to
reproduce from smoothed accelerations the sample-to-sample part of the torques (on a
closed-loop arm, the controller's reaction to the encoder noise: a few % of the torque). The
Savitzky-Golay second derivative is exactly a smoothing of the sampled second differences,
``a_n = sum_j g_j (y_{n-h+1+j} - 2 y_{n-h+j} + y_{n-h-1+j}) / dt^2`` with ``g`` the double
cumulative sum of its coefficients (``acceleration_kernel``); a torque held over each sample
(``jaxfdi.data``'s zero-order hold) moves the second difference at ``n`` by the mean of the
torques before and after ``t_n``. ``matched`` filters the recorded signal by that kernel, so
that both sides of ``tau = M a + h + friction`` are averaged alike (up to the variation of
``M``, ``h`` and the friction over the window). The first and last half window of each
recording are left out (``valid``). Terms linear in the velocity (viscous friction, the motor's
back-EMF) are averaged alike: the mean velocity over each sample, ``(y_{m+1} - y_m) / dt``,
through the same kernel (``matched_velocity``).
"""

from __future__ import annotations

import numpy as np

from jaxfdi._validation import check_positive, check_positive_int

DEFAULT_SMOOTHING = 0.15  # s, the window of the local fit (the rigid fit's default; docs/recordings.md)
DEFAULT_ORDER = 3  # degree of the local polynomial


def window_samples(seconds: float, dt: float, order: int) -> int:
    """The odd window length in samples nearest ``seconds`` (s) at ``dt`` (s), at least
    ``order + 2`` (a least-squares fit, not an interpolation)."""
    seconds = check_positive("smoothing (the differentiator's window, s)", seconds)
    n = int(round(seconds / dt)) // 2 * 2 + 1
    return max(n, order + 2 + (order + 1) % 2)


def derivatives(x: np.ndarray, mask: np.ndarray, dt: float, window: int, order: int = DEFAULT_ORDER) -> tuple:
    """The local polynomial fit of a padded batch ``x (B, N, J)`` with ``mask (B, N)``
    (recorded samples first, then padding).

    Returns:
      ``(value, rate, accel, valid)``: ``x`` smoothed, its first and second time derivatives
      (units of ``x`` per s and per s^2), each (B, N, J) (0 where not valid), and ``valid (B,
      N)``, the recorded samples at least half a window from either end.
    Raises:
      ValueError: a recording shorter than the window (named by its index).
    """
    order = check_positive_int("order (of the local polynomial)", order)
    if window % 2 == 0 or window <= order:
        raise ValueError(f"window must be an odd number of samples above the order {order}, got {window}")
    import scipy.signal  # noqa: PLC0415 (most of a second to import: the command line's start would pay it)

    x = np.asarray(x, np.float64)
    out = [np.zeros_like(x) for _ in range(3)]
    valid = np.zeros(mask.shape, bool)
    half = window // 2
    for b in range(x.shape[0]):
        n = int(np.sum(mask[b]))
        if n < window:
            raise ValueError(f"recording {b} has {n} samples, fewer than the differentiator's window of {window} ({window * dt:.3g} s); shorten the window")
        for d in range(3):
            out[d][b, :n] = scipy.signal.savgol_filter(x[b, :n], window, order, deriv=d, delta=dt, axis=0, mode="interp")
        valid[b, half : n - half] = True
    return out[0], out[1], out[2], valid


def acceleration_kernel(window: int, order: int, dt: float) -> np.ndarray:
    """``(window - 1,)``: the weights of the samples ``n - h .. n + h - 1`` (``h = window // 2``)
    of a signal held over each sample that the Savitzky-Golay acceleration at ``n`` averages
    (module docstring); they sum to 1."""
    import scipy.signal  # noqa: PLC0415 (as above)

    h2 = scipy.signal.savgol_coeffs(window, order, deriv=2, delta=dt, use="dot")
    g = np.cumsum(np.cumsum(h2 * dt * dt))[:-2]  # the last two vanish (h2 annihilates lines)
    return 0.5 * (np.concatenate([g, [0.0]]) + np.concatenate([[0.0], g]))


def matched(x: np.ndarray, mask: np.ndarray, window: int, order: int, dt: float) -> np.ndarray:
    """``x (B, N, J)``, a signal held over each sample (torques, voltages), averaged as the
    accelerations of ``derivatives`` are (``acceleration_kernel``); (B, N, J), 0 outside the
    valid samples."""
    x = np.asarray(x, np.float64)
    kernel = acceleration_kernel(window, order, dt)
    out = np.zeros_like(x)
    half = window // 2
    for b in range(x.shape[0]):
        n = int(np.sum(mask[b]))
        if n >= window:  # samples half .. n - half - 1 see window - 1 samples n - half .. n + half - 1
            view = np.lib.stride_tricks.sliding_window_view(x[b, :n], window - 1, axis=0)[: n - 2 * half]
            out[b, half : n - half] = view @ kernel
    return out


def matched_velocity(y: np.ndarray, mask: np.ndarray, window: int, order: int, dt: float) -> np.ndarray:
    """The velocity of angles ``y (B, N, J)`` (rad/s) averaged as ``matched`` averages a held
    signal: each sample's mean velocity ``(y_{m+1} - y_m) / dt`` through the acceleration's
    kernel (module docstring); (B, N, J), 0 outside the valid samples."""
    y = np.asarray(y, np.float64)
    step = np.diff(y, axis=1, append=y[:, -1:]) / dt  # the last (unused by valid samples) 0
    return matched(step, mask, window, order, dt)
