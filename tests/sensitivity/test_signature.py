"""``jaxfdi.sensitivity.signature`` on hand-made sensitivities (no simulation): the RMS matrix and
the signature against numpy, the structural isolability, and the isolability index against the
angles and the condition number of known fault directions."""

import numpy as np
import pytest

from jaxfdi import sensitivity as S
from sensitivity.cases import synthetic

NAMES = S.fault_names(3)


def encoder_only(n=50):
    """Residuals x_c1_1..3: A_i and E_i drive x_c1_i alike (ambiguous), Gx and Gy nothing."""
    rng = np.random.default_rng(0)
    res = np.zeros((n, 3, 8))
    for i in range(3):
        shape = rng.normal(size=n)
        res[:, i, i] = shape
        res[:, i, 3 + i] = -2.0 * shape  # the same direction, another size
    return synthetic(res, outputs=("theta1", "theta2", "theta3"), scale=[0.5, 1.0, 2.0])


def test_rms_and_the_signature_against_numpy():
    sens = encoder_only()
    res = np.asarray(sens.residuals) / np.array([0.5, 1.0, 2.0])[None, :, None]  # in thresholds
    np.testing.assert_allclose(S.rms_matrix(sens), np.sqrt(np.mean(res**2, axis=0)), rtol=1e-14)
    w = S.window_mask(sens.t, (0.01, 0.03))
    np.testing.assert_allclose(S.rms_matrix(sens, window=(0.01, 0.03)), np.sqrt(np.mean(res[w] ** 2, axis=0)), rtol=1e-14)
    sig = S.signature_matrix(sens)
    want = np.zeros((3, 8), bool)
    for i in range(3):
        want[i, [i, 3 + i]] = True
    np.testing.assert_array_equal(sig, want)
    norm = S.normalised_signature(sens)
    assert np.all(norm.max(0)[:6] == 1.0) and not np.any(norm[:, 6:])  # each seen column divided by its largest entry


def test_the_structural_result_of_a_signature():
    sig = S.signature_matrix(encoder_only())
    assert S.ambiguous_pairs(sig, NAMES) == [("A1", "E1"), ("A2", "E2"), ("A3", "E3")]
    assert S.undetectable(sig, NAMES) == ["Gx", "Gy"] and S.isolable_faults(sig, NAMES) == []
    iso = S.isolability(sig)
    np.testing.assert_array_equal(np.diag(iso), S.detectable(sig))
    assert not iso[0, 3] and iso[0, 1] and iso[0, 4] and not iso[0, 6]  # same column: not told apart; undetectable: never
    # a signature whose columns all differ and are all non-zero isolates every fault
    distinct = np.array([[(k >> b) & 1 for k in range(1, 9)] for b in range(4)], bool)
    assert S.isolable_faults(distinct, NAMES) == list(NAMES) and S.ambiguous_pairs(distinct, NAMES) == []


def test_the_isolability_index_of_known_directions():
    # two faults whose residual directions are constant over the run, 30 degrees apart; the
    # other faults never seen
    n, angle = 40, np.radians(30.0)
    res = np.zeros((n, 3, 8))
    res[:, 0, 0], res[:, 0, 1], res[:, 1, 1] = 1.0, 3.0 * np.cos(angle), 3.0 * np.sin(angle)
    sens = synthetic(res, outputs=("theta1", "theta2", "theta3"))
    idx = S.isolability_index(sens, faults=["A1", "A2"])
    assert idx.angle == pytest.approx(30.0, abs=1e-9) and idx.pair == ("A1", "A2")
    unit = np.array([[1.0, np.cos(angle)], [0.0, np.sin(angle)]])
    assert idx.condition == pytest.approx(np.linalg.cond(unit), rel=1e-9)
    assert S.isolability_index(sens, faults=["A1"]).angle == 90.0  # a single seen fault
    dead = S.isolability_index(sens, faults=["A1", "Gx"])
    assert dead.angle == 0.0 and dead.condition == np.inf  # Gx leaves no trace
    assert S.isolability_index(sens).angle == 0.0
