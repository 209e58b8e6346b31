"""Gradient tuning of the FDI gains through a smooth surrogate of the simulator, empirical threshold calibration, and the grid/random baselines."""

from jaxfdi.tuning.baselines import evaluation_batches, grid_candidates, hard_score, hard_statistics, random_candidates, search
from jaxfdi.tuning.calibrate import REPLAN_MIN_DURATION, REPLAN_SPEEDS, calibrate_thresholds, fault_free_runs, window_peaks
from jaxfdi.tuning.checkpoint import Checkpoints, TrainState, TuneStopped, load_checkpoint, run_identity, save_checkpoint
from jaxfdi.tuning.compare import CompareConfig, compare_generators, delay_curve, format_comparison
from jaxfdi.tuning.params import (
    EFFORT_FLOOR,
    TRAINABLE,
    TRANSFORMS,
    all_trainable,
    check_trainable,
    current_values,
    from_log,
    natural,
    residual_scale,
    to_log,
    trainable_for,
    trainable_of,
    with_gains,
    with_natural,
    with_threshold,
    with_tuned,
)
from jaxfdi.tuning.stability import char_poly, controller_radius, default_radius, loop_radii, n_feasible, schur_cohn, stability_margins
from jaxfdi.tuning.surrogate import (
    FORWARD,
    GRADIENT,
    THRESHOLD_RULES,
    SurrogateSeries,
    SurrogateSettings,
    SurrogateTerms,
    batched_series,
    check_false_alarm_rate,
    check_rule,
    make_settings,
    min_calibration_runs,
    objective,
    objective_terms,
    per_joint_rate,
    series_terms,
    stability_penalty,
    surrogate_rollout,
    surrogate_series,
    tail_factor,
    tail_runs,
    tail_threshold,
)
from jaxfdi.tuning.train import TuneConfig, TuneResult, check_start, objective_and_grad, optimiser, pick_final, train, tune
