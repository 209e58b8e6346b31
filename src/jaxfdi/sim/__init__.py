"""The batch simulator: data types, one scenario's step, the scan over time, batching over devices, scenario builders and the supervisor."""

from jaxfdi.sim.devices import (
    CPU_FLAGS,
    SCENARIO_AXIS,
    backends_started,
    configure_cpu,
    cpu_name,
    init_distributed,
    process_share,
    scenario_mesh,
    shard_scenarios,
)
from jaxfdi.sim.loop import SimState, finish, init_state, rollout, rollout_consts, sample_inputs, step
from jaxfdi.sim.params import SimParams, default_params
from jaxfdi.sim.records import Metrics, Scenario, Trajectory
from jaxfdi.sim.run import cast_floats, compiled_runner, prepare_batch, run_batch, run_chunked, simulate, validate_inputs, with_optimal_error
from jaxfdi.sim.scenarios import joints_for_tip, make_scenarios, sample_scenarios
from jaxfdi.sim.supervisor import CANT_REACH, Plan, Supervisor, initial_plan, replan, setpoint
