"""jaxfdi: a pure-JAX, differentiable batch simulator for blocked-actuator FDI in a planar arm."""

from .arm import Arm, absolute_angles, forward_kinematics, jacobian, joint_positions
from .faults import (
    Lock,
    all_fault_matrices,
    blocked_command,
    fault_code,
    fault_label,
    fault_matrix,
    validate_lock,
)
from .control import PIGains, minimum_jerk, pi_control, quintic_move
from .detection import DetectorSettings, Metrics
from .observer import ObserverGains, loop_matrix, spectral_radius
from .parallel import configure_cpu
from .plant import JointModel, lti_joints, servo_matrices, servo_zoh, zoh
from .scenarios import joints_for_tip, make_scenarios, sample_scenarios
from .supervisor import CANT_REACH, Supervisor
from .simulate import Scenario, SimParams, Trajectory, default_params, simulate, with_optimal_error

__version__ = "0.1.0"
from .workspace import (
    NearestResult,
    ZoneArcs,
    border_samples,
    distance_criterion,
    is_reachable,
    motion_criterion,
    nearest_reachable,
    optimal_reachable,
    zone_arcs,
)
from .tuning import (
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
from .sweep import (
    SweepSpec,
    grid_area,
    load_sweep,
    merge as merge_sweep,
    run_sweep,
    summarize_cells,
    zone_areas,
)
