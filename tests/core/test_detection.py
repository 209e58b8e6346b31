"""``jaxfdi.core.detection``: the adaptive threshold ``h + a e`` follows the commanded motion, the
undetectable flag predicts detection, and the sticking estimate of ``k`` is unbiased for the
reading of a partial fault it belongs to."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi

# --- adaptive threshold and excitation ---------------------------------------------------------


def fast_fault_free(n, seed):
    """Fault-free runs whose moves are as fast as the supervisor's re-plans (5 % mismatch, noise)."""
    return jaxfdi.sample_scenarios(n, seed=seed, faults=np.zeros((1, 3)), duration_range=(0.3, 0.4), encoder_noise=2e-4)


def test_adaptive_threshold_follows_the_commanded_motion():
    free = fast_fault_free(64, 21)
    blocked = jaxfdi.sample_scenarios(64, seed=22, faults=[[1, 0, 0], [0, 1, 0], [0, 0, 1]], encoder_noise=2e-4)
    common = dict(k_r=(237.4, 199.4, 161.0), k_i=(1366.4, 1159.8, 945.3), threshold=(0.13, 0.11, 0.09))
    fixed = jaxfdi.default_params(effort_gain=0.0, **common)
    adaptive = jaxfdi.default_params(effort_gain=0.15, **common)
    # with h at the noise floor, fast moves of a mismatched plant cross a fixed threshold ...
    assert np.mean(np.asarray(jaxfdi.simulate(free, params=fixed, n_steps=1500).false_alarm)) > 0.3
    # ... but not h + a e: x_c1 of a healthy joint is about (dK/K - dtau/tau) u
    assert not np.any(np.asarray(jaxfdi.simulate(free, params=adaptive, n_steps=1500).false_alarm))
    m = jaxfdi.simulate(blocked, params=adaptive, n_steps=3000)
    assert np.all(np.asarray(m.isolation_correct)) and np.nanmax(np.asarray(m.isolation_delay)) < 0.03


def test_undetectable_flag_predicts_detection():
    # onsets from mid-move to well after the move: faults at rest with little or no command
    base = jaxfdi.sample_scenarios(448, seed=23, faults=jaxfdi.all_fault_matrices(3)[1:], encoder_noise=2e-4)
    onset = np.asarray(base.move_start) + np.asarray(base.move_duration) * np.random.default_rng(3).uniform(0.3, 1.8, 448)
    sc = dataclasses.replace(base, onset=onset)
    params = jaxfdi.default_params(k_r=(237.4, 199.4, 161.0), k_i=(1366.4, 1159.8, 945.3), threshold=(0.13, 0.11, 0.09), effort_gain=0.15)
    m = jax.device_get(jaxfdi.simulate(sc, params=params, n_steps=3000))
    fault = np.asarray(sc.fault) > 0
    und, marg, det = np.asarray(m.undetectable), np.asarray(m.marginal), np.asarray(m.detected)
    excited = np.asarray(m.excited).any(1)
    assert und.sum() >= 5 and excited.sum() >= 200  # both kinds are present
    np.testing.assert_array_equal(und | marg | excited, np.asarray(m.faulty))  # every faulty run is one of three
    assert not np.any(und & marg) and not np.any(und & excited) and not np.any(marg & excited)
    # undetectable: no faulty joint can alarm (the noise-free twin plus the largest noise stays below h)
    assert not np.any(np.asarray(m.alarm)[und] & fault[und])
    # excited: the detector finds at least 99 % of them
    assert np.mean(det[excited]) >= 0.99
    # a joint blocked after the move and never commanded again is undetectable
    rest = jaxfdi.make_scenarios([0.1, 0.2, 0.3], [1.2, 1.0, 0.4], move_duration=1.0, fault=[0, 1, 0], onset=2.0)
    r = jaxfdi.simulate(rest, params=params, n_steps=3000, dtype=jnp.float64)
    assert bool(r.undetectable) and not bool(r.detected) and not bool(r.missed)


@pytest.mark.parametrize("k", [0.25, 0.5, 0.75])
def test_k_hat_is_unbiased_for_the_reading_it_belongs_to(k):
    sc = jaxfdi.make_scenarios([0.2, 0.3, 0.4], [1.2, 1.3, 1.4], fault=[k, k, k], onset=0.3, partial=[False, True])
    m = jaxfdi.simulate(sc, n_steps=2000, dtype=jnp.float64)
    sticking, mix = np.asarray(m.k_hat_sticking)[0], np.asarray(m.k_hat)[1]
    assert np.max(np.abs(sticking - k)) < 0.02 and np.max(np.abs(mix - k)) < 0.02, (sticking, mix)
    assert np.min(np.asarray(m.k_hat)[0]) > k + 0.15  # eq. 9 misreads the sticking joint (why both exist)
