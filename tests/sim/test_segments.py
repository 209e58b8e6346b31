"""``jaxfdi.sim.segments``: the supervised run as segments between the ticks, with the exact
solver as a program of its own, gives the run of the one program that has the solver inside
its scan (``Supervisor(inline=True)``)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi.sim import segments
from jaxfdi.sim.supervisor import Supervisor


def batch():
    """Blocks of every joint at different instants (re-plans at many ticks, one slot: some
    wait a tick), one unreachable target, a fault-free row; encoder noise."""
    rng = np.random.default_rng(3)
    start = rng.uniform(0.1, 0.5, (8, 3))
    goal = rng.uniform(0.6, 1.3, (8, 3))
    fault = [[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 1, 0], [0, 0, 1], [0, 0, 0], [1, 0, 0]]
    onset = [0.5, 0.3, 0.45, 0.5, 0.62, 0.7, np.inf, 0.41]
    return jaxfdi.make_scenarios(start, goal, move_duration=1.0, fault=fault, onset=onset, encoder_noise=2e-4, seed=np.arange(8))


@pytest.fixture(scope="module")
def both():
    sc = batch()
    # 2003 samples: 200 ticks, then a 3-sample tail without one
    runs = {
        inline: jaxfdi.simulate(sc, n_steps=2003, record=True, dtype=jnp.float64, supervisor=Supervisor(slots=1, inline=inline)) for inline in (False, True)
    }
    return sc, runs


def test_segments_equal_the_one_program_run(both):
    # two programs compiled apart (the solver with other emitters): equal to float64 rounding
    _, runs = both
    (seg, seg_traj), (one, one_traj) = runs[False], runs[True]
    assert int(np.sum(seg.replanned)) >= 6 and np.any(np.asarray(seg.alarm_unreachable))
    for name in ("alarm_time", "final_theta", "final_tip_error", "optimal_tip_error", "recovery_time", "theta0_hat", "joint_motion", "diagnosis"):
        np.testing.assert_allclose(np.asarray(getattr(seg, name)), np.asarray(getattr(one, name)), rtol=1e-9, atol=1e-12, err_msg=name)
    for name in ("replanned", "alarm_unreachable", "alarm_correct"):
        np.testing.assert_array_equal(np.asarray(getattr(seg, name)), np.asarray(getattr(one, name)), err_msg=name)
    for name in ("setpoint", "theta", "x_c1", "alarm", "tip"):
        np.testing.assert_allclose(np.asarray(getattr(seg_traj, name)), np.asarray(getattr(one_traj, name)), rtol=1e-9, atol=1e-12, err_msg=name)
    assert np.asarray(seg_traj.theta).shape == (8, 2003, 3)


def test_streamed_metrics_equal_the_recorded_run(both):
    # the buffers of the recorded signals change nothing else: the streamed run gives the
    # same metrics (the same programs but for the buffers)
    sc, runs = both
    streamed = jaxfdi.simulate(sc, n_steps=2003, dtype=jnp.float64, supervisor=Supervisor(slots=1))
    for name in ("final_theta", "final_tip_error", "recovery_time", "alarm_time"):
        np.testing.assert_allclose(np.asarray(getattr(streamed, name)), np.asarray(getattr(runs[False][0], name)), rtol=1e-12, atol=1e-15, err_msg=name)


def test_changing_supervisor_numbers_does_not_recompile(both):
    sc, _ = both
    before = segments.programs.cache_info().currsize
    solver = segments.solver_program(tuple(jax.local_devices()))
    compiled = solver.jitted._cache_size()
    a = jaxfdi.simulate(sc, n_steps=2003, dtype=jnp.float64, supervisor=Supervisor(slots=1, speed=1.5))
    b = jaxfdi.simulate(sc, n_steps=2003, dtype=jnp.float64, supervisor=Supervisor(slots=1))
    assert segments.programs.cache_info().currsize == before
    assert solver.jitted._cache_size() == compiled
    assert not np.allclose(np.asarray(a.recovery_time), np.asarray(b.recovery_time), equal_nan=True)  # the number took effect


def test_the_optimal_errors_of_any_batch_reuse_the_tick_solver():
    """The exact optimal-error pass after a supervised run answers every row with the tick
    solver's program (no 1024-row program to compile) for every batch size and device count:
    a default supervisor's slots take at most ``MAX_CALLS`` calls."""
    from jaxfdi.sim.supervisor import n_slots

    for d in (1, 2, 16):
        calls = [-(-n // (n_slots(Supervisor(), -(-n // d)) * d)) for n in range(1, 40000)]
        assert max(calls) <= segments.MAX_CALLS, (d, max(calls))
    assert -(-2000 // n_slots(Supervisor(), 2000)) > 64  # the bound before: 2000 rows compiled a second solver


def test_pack_round_trip_and_bad_settings():
    from jaxfdi.sim.lanes import pack, packing, unpack

    tree = {
        "a": jnp.arange(12, dtype=jnp.float32).reshape(3, 4),
        "b": (jnp.ones(4, bool), jnp.arange(8, dtype=jnp.int32).reshape(2, 4)),
        "c": jnp.zeros((2, 3, 4), jnp.float32),
    }
    layout = packing(tree)
    arrays = pack(tree, layout)
    assert len(arrays) == 3 and arrays[layout.dtypes.index("float32")].shape == (9, 4)
    back = unpack(arrays, layout)
    for x, y in zip(jax.tree_util.tree_leaves(tree), jax.tree_util.tree_leaves(back)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert x.dtype == y.dtype
    whole = packing(tree, lanes=False)
    assert [a.shape for a in pack(tree, whole)] == [(4,), (36,), (8,)]
    with pytest.raises(ValueError, match="supervisor.inline"):
        jaxfdi.simulate(batch(), n_steps=10, supervisor=Supervisor(inline="yes"))
    with pytest.raises(ValueError, match="supervisor.slots"):
        jaxfdi.simulate(batch(), n_steps=10, supervisor=dataclasses.replace(Supervisor(), slots=-1))
