"""Residual generators beside the paper's observer: a per-joint Kalman filter with a windowed chi-square statistic, a per-joint healthy/blocked IMM bank, the generalized momentum observer (coupled arm and servos) and the servos' model parity relation."""

from jaxfdi.residuals.kalman import (
    GaussianEstimate,
    ImmSettings,
    ImmState,
    KalmanSettings,
    KalmanState,
    check_imm,
    check_kalman,
    imm_estimate,
    imm_init,
    imm_update,
    kalman_init,
    kalman_update,
)
from jaxfdi.residuals.momentum import (
    MomentumSettings,
    MomentumState,
    check_momentum,
    momentum,
    momentum_init,
    momentum_rate,
    momentum_settings,
    momentum_update,
    servo_momentum_init,
    servo_momentum_update,
)
from jaxfdi.residuals.parity import ParitySettings, ParityState, check_parity, parity_coefficients, parity_init, parity_residual, parity_update
