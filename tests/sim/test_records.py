"""``jaxfdi.sim.records``: ``Metrics`` is made of the fields of ``FdiOutcome`` and
``SupervisorOutcome``, and splits back into them."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import jaxfdi
from jaxfdi.core.detection import FdiOutcome
from jaxfdi.sim.records import Metrics
from jaxfdi.sim.supervisor import SupervisorOutcome


def test_metrics_is_made_of_the_two_outcomes():
    names = [f.name for part in (FdiOutcome, SupervisorOutcome) for f in dataclasses.fields(part)]
    assert [f.name for f in dataclasses.fields(Metrics)] == names and len(names) == 40
    fdi = FdiOutcome(**{f.name: np.full(2, i) for i, f in enumerate(dataclasses.fields(FdiOutcome))})
    sup = SupervisorOutcome(**{f.name: np.full(2, -i) for i, f in enumerate(dataclasses.fields(SupervisorOutcome))})
    m = Metrics.combine(fdi, sup)
    assert m.detected[0] == fdi.detected[0] and m.final_tip_error[0] == sup.final_tip_error[0]
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(np.array_equal, m.fdi, fdi))
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(np.array_equal, m.supervision, sup))
    assert len(jax.tree_util.tree_leaves(m)) == 40 and Metrics.__doc__ and jaxfdi.Metrics is Metrics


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
