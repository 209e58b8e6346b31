"""jaxfdi: a pure-JAX, differentiable batch simulator for blocked-actuator FDI in a planar arm.

The names below are the documented API; the subpackages (``core``, ``dynamics``,
``kinematics``, ``sim``, ``tuning``, ``sweep``) hold the rest. ``docs/architecture.md`` maps them.
"""

from jaxfdi import data, dynamics, io, report, residuals, sweep, tuning
from jaxfdi.compilecache import enable_compilation_cache
from jaxfdi.core import (
    Arm,
    DetectorSettings,
    JointModel,
    Lock,
    ObserverGains,
    PIGains,
    absolute_angles,
    all_fault_matrices,
    blocked_command,
    fault_code,
    fault_label,
    fault_matrix,
    forward_kinematics,
    jacobian,
    joint_positions,
    loop_matrix,
    lti_joints,
    minimum_jerk,
    pi_control,
    quintic_move,
    servo_matrices,
    servo_zoh,
    spectral_radius,
    validate_lock,
    zoh,
)
from jaxfdi.dynamics import RigidArm, rigid_arm
from jaxfdi.kinematics import (
    NearestResult,
    ZoneArcs,
    border_samples,
    distance_criterion,
    grid_area,
    is_reachable,
    motion_criterion,
    nearest_reachable,
    optimal_reachable,
    zone_arcs,
    zone_areas,
)
from jaxfdi.sensitivity import (
    Sensitivity,
    ambiguous_pairs,
    fault_names,
    inverse_sensitivity,
    isolability,
    isolability_index,
    output_sensitivities,
    select_outputs,
    sensitivity_matrix,
    signature_matrix,
)
from jaxfdi.sim import (
    CANT_REACH,
    Metrics,
    Scenario,
    SimParams,
    Supervisor,
    Trajectory,
    configure_cpu,
    default_params,
    joints_for_tip,
    make_scenarios,
    sample_scenarios,
    simulate,
    with_optimal_error,
)
from jaxfdi.sweep import SweepSpec, load_sweep, run_sweep, summarize_cells
from jaxfdi.sweep import merge as merge_sweep
from jaxfdi.tuning import (
    SurrogateSettings,
    TuneResult,
    hard_statistics,
    make_settings,
    objective,
    objective_terms,
    stability_margins,
    surrogate_rollout,
    tune,
)

__version__ = "0.1.0"
