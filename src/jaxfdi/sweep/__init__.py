"""Parameter sweeps: the TOML spec, deterministic chunks, resumable run folders, the runner, summaries and the kinematic sweeps."""

from jaxfdi.sweep.chunks import chunk_rows, chunk_scenarios, finish_chunk, metrics_columns, put_column, run_chunk, start_chunk
from jaxfdi.sweep.columns import RECOVER_TOL, SUMMARY_COLUMNS
from jaxfdi.sweep.factors import Factor
from jaxfdi.sweep.kinematic import reach_map, run_reach_map, run_zone_area
from jaxfdi.sweep.runner import my_chunks, run_sweep
from jaxfdi.sweep.schema import (
    ARM_KEYS,
    FIXED_ONLY,
    FORMAT,
    INF,
    KINDS,
    OUTPUT_KEYS,
    PARAM_FACTORS,
    PLOT_KEYS,
    SCENARIO_DEFAULTS,
    SCENARIO_FACTORS,
    SUPERVISOR_KEYS,
    SWEEP_KEYS,
    TOP_KEYS,
    factor_rule,
)
from jaxfdi.sweep.spec import SweepSpec, cell_params, config_hash, describe, load_sweep
from jaxfdi.sweep.store import chunk_path, load_results, manifest, missing_chunks, prepare_out, wait_for_chunks, wait_for_manifest
from jaxfdi.sweep.summary import cell_table, merge, summarize_cells
