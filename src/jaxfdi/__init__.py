"""jaxfdi: a pure-JAX, differentiable batch simulator for blocked-actuator FDI in a planar arm."""

import os as _os
import sys as _sys

# XLA reads XLA_FLAGS when jax is first imported. Single-threaded CPU kernels make the
# small per-sample kernels of the scan ~1.5x faster (benchmarks/bench_simulate.py); cores
# are used through one device each instead (jaxfdi.configure_cpu). The classic CPU fusion
# emitters compile the simulator ~30 % faster at equal speed (measured side by side). Set
# JAXFDI_KEEP_XLA_FLAGS=1, or import jax first, to leave XLA's defaults alone.
_CPU_FLAGS = {"xla_cpu_multi_thread_eigen": "false", "xla_cpu_use_fusion_emitters": "false"}
if "jax" not in _sys.modules and not _os.environ.get("JAXFDI_KEEP_XLA_FLAGS"):
    _flags = _os.environ.get("XLA_FLAGS", "")
    _flags += "".join(f" --{k}={v}" for k, v in _CPU_FLAGS.items() if k not in _flags)
    _os.environ["XLA_FLAGS"] = _flags.strip()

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
