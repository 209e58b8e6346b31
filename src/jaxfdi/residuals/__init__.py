"""Residual generators: the paper's observer and its peers behind one protocol
(``ResidualGenerator``), looked up by name in one registry.

Built in: the paper's model-following observer (``ObserverSettings``), the generalized momentum
observer (coupled arm and servos), a per-joint Kalman filter with a windowed chi-square
statistic, a per-joint healthy/blocked IMM bank and the servos' model parity relation.
"""

from jaxfdi.residuals.base import ResidualGenerator
from jaxfdi.residuals.imm import ImmSettings, ImmState, check_imm, imm_estimate, imm_init, imm_update
from jaxfdi.residuals.kalman import GaussianEstimate, KalmanSettings, KalmanState, check_kalman, kalman_init, kalman_update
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
from jaxfdi.residuals.observer import ObserverSettings
from jaxfdi.residuals.parity import ParitySettings, ParityState, check_parity, parity_coefficients, parity_init, parity_residual, parity_update
from jaxfdi.residuals.registry import (
    BUILTIN,
    check_generator_name,
    default_generator,
    detector_defaults,
    generator_class,
    generator_name,
    generator_names,
    generator_of,
    register,
    unregister,
)
from jaxfdi.residuals.torque import TorqueSettings, TorqueState, torque_bound, tracking_filter
