"""Hand-made ``Sensitivity`` values (no simulation) for the tests of the signature, the output
selection and the inverse estimate."""

from __future__ import annotations

import numpy as np

from jaxfdi.sensitivity import Sensitivity, fault_names, residual_names, signal_names


def synthetic(residuals, outputs=("theta1", "theta2", "theta3", "gripper"), scale=None, dt=1e-3, nominal=None) -> Sensitivity:
    """A ``Sensitivity`` of the 3-joint arm's output set ``outputs`` whose residual derivatives
    are ``residuals (N, n_res, 8)`` (or ``(B, N, n_res, 8)``); output derivatives of zero."""
    residuals = np.asarray(residuals, np.float64)
    res_names = residual_names(tuple(outputs), 3)
    out_names = signal_names(tuple(outputs), 3)
    assert residuals.shape[-2:] == (len(res_names), 8), (residuals.shape, res_names)
    n = residuals.shape[-3]
    lead = residuals.shape[:-3]
    return Sensitivity(
        t=np.arange(n) * dt,
        outputs=np.zeros(lead + (n, len(out_names), 8)),
        residuals=residuals,
        nominal_outputs=np.zeros(lead + (n, len(out_names))),
        nominal_residuals=np.zeros(lead + (n, len(res_names))) if nominal is None else np.asarray(nominal, np.float64),
        residual_scale=np.ones(len(res_names)) if scale is None else np.asarray(scale, np.float64),
        output_set=tuple(outputs),
        output_names=out_names,
        residual_names=res_names,
        fault_names=fault_names(3),
        n_joints=3,
    )
