"""``jaxfdi.identify.smoothing``: the local fit differentiates polynomials exactly, its
acceleration is exactly the matched average of a held acceleration, edges and short recordings
are handled."""

import numpy as np
import pytest
import scipy.signal

from jaxfdi.identify.smoothing import acceleration_kernel, derivatives, matched, matched_velocity, window_samples

DT = 1e-3


def test_a_cubic_is_differentiated_exactly():
    t = np.arange(300) * DT
    x = np.stack([1 + 2 * t - 3 * t**2 + 4 * t**3, np.sin(0 * t) + 0.5], -1)[None]
    mask = np.ones((1, 300), bool)
    value, rate, accel, valid = derivatives(x, mask, DT, 51, 3)
    np.testing.assert_allclose(value[0][valid[0]], x[0][valid[0]], atol=1e-10)
    np.testing.assert_allclose(rate[0][valid[0], 0], (2 - 6 * t + 12 * t**2)[valid[0]], atol=1e-8)
    np.testing.assert_allclose(accel[0][valid[0], 0], (-6 + 24 * t)[valid[0]], atol=1e-6)
    assert valid[0].sum() == 300 - 50 and not valid[0, :25].any() and valid[0, 25]


def test_the_acceleration_is_the_matched_average_of_a_held_acceleration():
    rng = np.random.default_rng(0)
    n = 400
    alpha = rng.normal(size=(n, 2)) * 5 + np.sin(np.arange(n) * DT * 20)[:, None]  # held over each sample
    theta, omega = np.zeros((n, 2)), np.zeros((n, 2))
    for m in range(n - 1):  # exact integration of the held acceleration
        theta[m + 1] = theta[m] + omega[m] * DT + alpha[m] * DT**2 / 2
        omega[m + 1] = omega[m] + alpha[m] * DT
    mask = np.ones((1, n), bool)
    window = 61
    _, _, accel, valid = derivatives(theta[None], mask, DT, window, 3)
    np.testing.assert_allclose(matched(alpha[None], mask, window, 3, DT)[valid], accel[valid], rtol=0, atol=1e-7)
    # the mean velocity over each sample, through the same kernel
    mean_velocity = omega + alpha * DT / 2
    np.testing.assert_allclose(matched_velocity(theta[None], mask, window, 3, DT)[valid], matched(mean_velocity[None], mask, window, 3, DT)[valid], atol=1e-9)
    k = acceleration_kernel(window, 3, DT)
    assert k.shape == (window - 1,) and k.sum() == pytest.approx(1.0) and np.allclose(k, k[::-1])
    # scipy's second derivative is the same average of second differences
    h2 = scipy.signal.savgol_coeffs(window, 3, deriv=2, delta=DT, use="dot")
    assert np.allclose(np.cumsum(np.cumsum(h2 * DT * DT))[-2:], 0, atol=1e-12)


def test_padded_batches_windows_and_short_recordings():
    x = np.zeros((2, 100, 1))
    x[0, :, 0] = np.arange(100) * DT * 3.0  # 3 rad/s
    mask = np.ones((2, 100), bool)
    mask[1, 60:] = False
    _, rate, _, valid = derivatives(x, mask, DT, 21, 3)
    assert valid[1].sum() == 60 - 20 and not valid[1, 50:].any() and valid[0].sum() == 80
    np.testing.assert_allclose(rate[0, valid[0], 0], 3.0)
    assert window_samples(0.15, DT, 3) == 151 and window_samples(0.001, DT, 3) == 5 and window_samples(0.02, DT, 2) == 21
    with pytest.raises(ValueError, match="recording 1 has 60 samples"):
        derivatives(x, mask, DT, 61, 3)
    with pytest.raises(ValueError, match="odd number"):
        derivatives(x, mask, DT, 20, 3)
    with pytest.raises(ValueError, match="smoothing"):
        window_samples(0.0, DT, 3)
