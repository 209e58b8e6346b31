"""The sensitivity-matrix method (paper, section 5): which measured outputs reveal which faults.

The fault parameters of a scenario, for an arm with ``J`` joints (``fault_names``):

* ``A1 .. AJ``: the actuator fault level ``k_i`` (``Scenario.fault``, dimensionless; the
  sticking plant ``x_{n+1} = (1 - k) free_step + k (theta_n, 0)``);
* ``E1 .. EJ``: the encoder biases ``b_i`` in rad (``SensorFaults.bias``);
* ``Gx, Gy``: the gripper-sensor bias in m (``SensorFaults.gripper_bias``).

``sensitivity_matrix`` differentiates the recorded signals of a noise-free run with respect to
all of them at once, by forward-mode autodiff through the simulator (``jax.jvp`` on a batch of
unit tangents, one per parameter), batched over scenarios. It gives, per sample, the
derivatives of the **measured outputs** (the readings ``y_i`` of the chosen encoders, ``X_g``)
and of the **residuals** the FDI structure computes from them (``x_c1,i`` on each chosen
encoder, the gripper parity ``r_g = X_g - T(y)`` with ``X_g``, see ``jaxfdi.core.diagnosis``).

From it:

* ``signature_matrix``: the fault signature matrix, residual rows by fault columns: the RMS
  of each sensitivity over a window, each residual in units of its alarm threshold, each
  fault column divided by its largest entry, thresholded (``tol``);
* ``isolability`` / ``ambiguous_pairs`` / ``undetectable``: the structural result, a pair of
  faults is distinguishable when both are detectable and their signature columns differ;
* ``isolability_index``: the smallest angle between two fault directions (the residual
  sensitivities stacked over the window and the scenarios, threshold-scaled) and the
  condition number of the block, a quantitative margin beside the structural yes/no;
* ``select_outputs``: the smallest measured-output set whose signatures isolate a requested
  set of faults, ties broken by the largest index (exhaustive over the non-empty subsets);
* ``inverse_sensitivity``: least-squares estimates of the fault parameters from residual
  deviations over a window, to report beside the threshold logic.

With the encoders alone, an actuator and the encoder of the same joint both move only
``x_c1,i``: ambiguous, never mis-isolated. With ``X_g`` an encoder fault also moves ``r_g``
(along the Jacobian column ``J_i``) and an actuator fault does not (the encoders and the
gripper both see the real joint): every single actuator and encoder fault is isolable.

Sensitivities are taken around the given scenario with its noise off (the derivative of the
noise-free trajectory). For the decoupled servo model of the FDI structure every output set
is composed, exactly, from two runs (every encoder used, no encoder used): each joint's
observer depends only on its own encoder. A coupled observer model (``RigidArm``) runs the
simulator once per output set.

Modules: ``names`` (fault, output and residual names, units, input checks), ``runs`` (the
forward-mode runs and ``Sensitivity``), ``signature`` (signatures, isolability and its index),
``selection`` (``select_outputs``), ``inverse`` (``inverse_sensitivity``, ``with_faults``).
"""

from jaxfdi.sensitivity.inverse import InverseEstimate, checked_observed, inverse_sensitivity, residuals_of, with_faults
from jaxfdi.sensitivity.names import (
    DEFAULT_STEPS,
    DEFAULT_TOL,
    FAULT_UNITS,
    Names,
    Window,
    all_outputs,
    check_faults_names,
    check_onset,
    check_output_set,
    check_tol,
    fault_names,
    fault_unit,
    residual_names,
    signal_names,
    window_mask,
)
from jaxfdi.sensitivity.runs import (
    SIGNALS,
    Prepared,
    Sensitivity,
    assemble,
    check_dtype,
    compose,
    every_output_set,
    nominal_scenario,
    output_sensitivities,
    perturbed,
    prepare,
    sensitivity_matrix,
    tangent_run,
    with_onset,
)
from jaxfdi.sensitivity.selection import Candidate, Selection, candidate, no_selection, select_outputs
from jaxfdi.sensitivity.signature import (
    IsolabilityIndex,
    ambiguous_pairs,
    detectable,
    isolability,
    isolability_index,
    isolable_faults,
    normalised_signature,
    output_rms,
    pairwise_angles,
    rms_matrix,
    signature_matrix,
    stacked,
    undetectable,
)
