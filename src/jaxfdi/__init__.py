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
