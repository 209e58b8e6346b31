"""``jaxfdi.sensitivity.selection.select_outputs`` over hand-made sensitivities of two output sets
(no simulation): the smallest set that isolates the faults, its pairs, and the error when none does."""

import numpy as np
import pytest

from jaxfdi import sensitivity as S
from sensitivity.cases import synthetic


def output_sets(gripper_sees_e1=True):
    """theta1 alone: x_c1_1 sees A1 and E1 alike. theta1 + gripper: r_gx sees E1 (unless told not to)."""
    n = 30
    shape = np.sin(np.linspace(0, 3, n))
    enc = np.zeros((n, 1, 8))
    enc[:, 0, 0], enc[:, 0, 3] = shape, 2 * shape
    grip = np.zeros((n, 3, 8))
    grip[:, 0, 0], grip[:, 0, 3] = shape, 2 * shape
    if gripper_sees_e1:
        grip[:, 1, 3] = np.cos(np.linspace(0, 3, n))
    grip[:, 1, 6], grip[:, 2, 7] = 1.0, 1.0  # the gripper biases on their own components
    return {
        ("theta1",): synthetic(enc, outputs=("theta1",)),
        ("theta1", "gripper"): synthetic(grip, outputs=("theta1", "gripper")),
    }


def test_the_smallest_isolating_set_is_chosen():
    sets = output_sets()
    sel = S.select_outputs(["A1", "E1"], sensitivities=sets)
    assert sel.outputs == ("theta1", "gripper") and sel.faults == ("A1", "E1")
    assert sel.residual_names == ("x_c1_1", "r_gx", "r_gy")
    assert sel.pairs == [("A1", "x_c1_1"), ("E1", "x_c1_1"), ("E1", "r_gx")]
    assert [c.outputs for c in sel.candidates] == [("theta1",), ("theta1", "gripper")]  # smallest first
    assert not sel.candidates[0].isolates and sel.candidates[0].ambiguous == [("A1", "E1")]
    # one fault the encoder sees alone: the single output suffices
    assert S.select_outputs(["A1"], sensitivities=sets).outputs == ("theta1",)
    assert S.select_outputs(["Gx"], sensitivities=sets).outputs == ("theta1", "gripper")


def test_no_output_set_says_why():
    sets = output_sets(gripper_sees_e1=False)
    with pytest.raises(ValueError, match=r"faults: no set of measured outputs isolates A1, E1: some pair has the same signature in every output set"):
        S.select_outputs(["A1", "E1"], sensitivities=sets)
    with pytest.raises(ValueError, match=r"isolates A1, A2: A2 leaves no trace in any output along this run"):
        S.select_outputs(["A1", "A2"], sensitivities=sets)
    with pytest.raises(ValueError, match="sensitivities must hold at least one output set"):
        S.select_outputs(["A1"], sensitivities={})
