"""Identification of the nominal model from recordings, by gradients through the simulator's own
models: the decoupled servos (``fit_servo``: per joint ``tau``, ``K`` and an input offset, by
multiple shooting) and the coupled rigid arm (``fit_rigid``: masses, centres of mass, inertias,
armature, friction and motor constants through its inverse dynamics), each with a
training/validation split over the recordings, Gauss-Newton standard errors and the parameter
combinations the data do not identify. ``docs/recordings.md`` walks through both.
"""

from jaxfdi.identify.base import BaseParameters, arm_of_standard, base_parameters, inverse_dynamics, regressor, standard_names, standard_parameters
from jaxfdi.identify.optimize import METHODS, Minimum, minimize
from jaxfdi.identify.rigid import FITTABLE, MECHANICS, MOTOR, RigidFit, fit_rigid
from jaxfdi.identify.servo import DEFAULT_WINDOW, ServoFit, fit_servo, servo_coefficients
from jaxfdi.identify.smoothing import DEFAULT_ORDER, DEFAULT_SMOOTHING, acceleration_kernel, derivatives, matched, matched_velocity, window_samples
from jaxfdi.identify.stats import Uncertainty, gauss_newton, split_recordings
