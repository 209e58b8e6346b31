"""The small shared pieces: fixed-size chunks, named seed streams, the flat parameter
setter, the split of Metrics, TuneConfig checks and the progress callbacks."""

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxfdi
from jaxfdi import seeds, tuning
from jaxfdi.batching import map_chunks, pad_batch, pad_to, take_rows
from jaxfdi.cli.progress import Bar
from jaxfdi.core.detection import FdiOutcome
from jaxfdi.sim.params import with_values
from jaxfdi.sim.supervisor import SupervisorOutcome


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 40), size=st.integers(1, 16))
def test_map_chunks_equals_one_call_and_reports_progress(n, size):
    x = np.arange(n * 3, dtype=np.float64).reshape(n, 3)
    tree = dict(a=x, b=np.arange(n))
    calls, shapes = [], []

    def fn(chunk):
        shapes.append(chunk["a"].shape)
        return dict(s=chunk["a"].sum(-1) + chunk["b"], t=2 * chunk["a"])

    out = map_chunks(fn, tree, size, progress=lambda done, total, info: calls.append((done, total)))
    np.testing.assert_array_equal(out["s"], x.sum(-1) + np.arange(n))
    np.testing.assert_array_equal(out["t"], 2 * x)
    assert set(shapes) == {(size, 3)}  # one shape: one compilation
    assert calls == [(min(lo + size, n), n) for lo in range(0, n, size)]


def test_padding_repeats_the_last_row_and_refuses_to_shrink():
    tree = dict(a=np.array([[1.0, 2.0], [3.0, 4.0]]))
    np.testing.assert_array_equal(pad_to(tree, 4)["a"], [[1, 2], [3, 4], [3, 4], [3, 4]])
    padded, n = pad_batch(tree, 3)
    assert n == 2 and padded["a"].shape == (3, 2)
    with pytest.raises(ValueError, match="larger than the chunk size"):
        pad_to(tree, 1)
    m = jaxfdi.Metrics(**{f.name: np.arange(4) for f in dataclasses.fields(jaxfdi.Metrics)})
    assert take_rows(m, [3, 1]).detected.tolist() == [3, 1]


def test_seed_streams_are_reproducible_distinct_and_named():
    a = seeds.stream_seed(7, "tune_faulty", 3)
    assert a == seeds.stream_seed(7, "tune_faulty", 3)
    drawn = {seeds.stream_seed(s, name, i) for s in (0, 1) for name in seeds.STREAMS for i in range(20)}
    assert len(drawn) == 2 * len(seeds.STREAMS) * 20  # no collisions between seeds, streams, entries
    # a stream is the child SeedSequence(seed).spawn would give
    child = np.random.SeedSequence(7).spawn(seeds.STREAMS.index("tune_faulty") + 1)[-1].spawn(4)[-1]
    assert np.array_equal(seeds.stream(7, "tune_faulty", 3).generate_state(2), child.generate_state(2))
    with pytest.raises(ValueError, match="unknown random stream"):
        seeds.stream(0, "no_such_stream")


def test_with_values_changes_only_the_named_fields():
    p = jaxfdi.default_params()
    q = with_values(p, k_r=5.0, hold=7, effort_pole=0.9)
    assert q.observer.k_r.tolist() == [5.0, 5.0, 5.0] and q.observer.k_r.dtype == np.float64
    assert int(q.detector.hold) == 7 and float(q.detector.effort_pole) == 0.9
    np.testing.assert_array_equal(q.observer.k_i, p.observer.k_i)
    np.testing.assert_array_equal(q.controller.kp, p.controller.kp)
    assert q == dataclasses.replace(q)  # still a frozen dataclass
    with pytest.raises(ValueError, match="unknown parameter 'k_x'"):
        with_values(p, k_x=1.0)
    r = jaxfdi.default_params(k_r=5.0, hold=7, effort_pole=0.9)
    for a, b in zip(jax.tree_util.tree_leaves(q), jax.tree_util.tree_leaves(r)):
        np.testing.assert_array_equal(a, b)


def test_metrics_is_the_fdi_outcome_and_the_supervisor_outcome():
    fdi_names = [f.name for f in dataclasses.fields(FdiOutcome)]
    sup_names = [f.name for f in dataclasses.fields(SupervisorOutcome)]
    assert [f.name for f in dataclasses.fields(jaxfdi.Metrics)] == fdi_names + sup_names
    assert not set(fdi_names) & set(sup_names)
    m = jaxfdi.simulate(jaxfdi.sample_scenarios(8, seed=2), n_steps=257, dtype=jnp.float64)  # a horizon no other test compiles
    again = jaxfdi.Metrics.combine(m.fdi, m.supervision)
    for f in dataclasses.fields(m):
        np.testing.assert_array_equal(getattr(again, f.name), getattr(m, f.name))
    assert isinstance(m.fdi, FdiOutcome) and isinstance(m.supervision, SupervisorOutcome)


def test_tune_config_checks_every_field_before_anything_runs():
    c = tuning.TuneConfig(batch_size=64)
    assert c.n_fault_free == 16 and c.trainable is None and tuning.trainable_for(jaxfdi.default_params()) == tuning.TRAINABLE
    for bad, match in [
        (dict(iterations=0), "iterations must be a positive integer"),
        (dict(budget=-1.0), "budget"),
        (dict(temperature_end=0.0), "temperature_end"),
        (dict(fault_free_fraction=1.0), "fault_free_fraction = 1 is outside its allowed range"),
        (dict(mismatch=1.5), "mismatch = 1.5"),
        (dict(trainable=("k_r", "hold")), "trainable must be a non-empty subset"),
        (dict(batch_size=2), "batch_size must be at least 3"),
        (dict(seed=-1), "seed must be an integer in [0, 2**32)"),
        (dict(seed=1.5), "seed must be an integer in [0, 2**32)"),
    ]:
        with pytest.raises(ValueError, match=re.escape(match)):
            tuning.TuneConfig(**bad)
    with pytest.raises(ValueError, match="calibration_runs must be 0 or at least"):
        tuning.TuneConfig(calibration_runs=10).check_for(3)


def test_tune_reports_progress_and_schedules_follow_optax():
    calls = []
    res = jaxfdi.tune(
        iterations=3,
        batch_size=8,
        n_steps=120,
        calibration_runs=0,
        recalibrate_every=0,
        trainable=("k_r",),
        progress=lambda d, t, i: calls.append((d, t, sorted(i))),
    )
    assert [c[:2] for c in calls] == [(1, 3), (2, 3), (3, 3)] and calls[0][2] == ["T", "delay", "h", "obj"]
    lr = [r["learning_rate"] for r in res.history]
    temp = [r["temperature"] for r in res.history]
    np.testing.assert_allclose(lr, [0.05, 0.05 * 0.55, 0.005], rtol=1e-6)  # cosine to a tenth
    np.testing.assert_allclose(temp, [0.1, np.sqrt(0.1 * 0.01), 0.01], rtol=1e-6)  # geometric


def test_progress_bar_follows_absolute_counts(capsys):
    with Bar("x", "it") as bar:
        bar(3, 10, {})
        bar(7, 10, {"rate": "1"})
        assert bar.bar.n == 7 and bar.bar.total == 10
    with Bar("y", enabled=False) as off:
        off(1, 2, {})
        assert off.bar is None
