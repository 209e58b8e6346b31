"""``jaxfdi.sensitivity.names``: the fault parameters, outputs and residuals by name and unit, and
the checks of names, onsets, ``tol`` and time windows."""

import numpy as np
import pytest

from jaxfdi.sensitivity import names


def test_names_and_units_of_the_three_joint_arm():
    assert names.fault_names(3) == ("A1", "A2", "A3", "E1", "E2", "E3", "Gx", "Gy")
    assert [names.fault_unit(f) for f in ("A2", "E1", "Gy")] == ["", "rad", "m"]
    assert names.all_outputs(3) == ("theta1", "theta2", "theta3", "gripper")
    assert names.residual_names(("theta1", "theta3"), 3) == ("x_c1_1", "x_c1_3")
    assert names.residual_names(("theta2", "gripper"), 3) == ("x_c1_2", "r_gx", "r_gy")
    assert names.signal_names(("theta2", "gripper"), 3) == ("theta2", "X_gx", "X_gy")
    assert names.fault_names(1) == ("A1", "E1", "Gx", "Gy")


def test_sets_of_names_come_back_in_their_canonical_order():
    assert names.check_faults_names("faults", None, 3) == names.fault_names(3)
    assert names.check_faults_names("faults", "E2,A1", 3) == ("A1", "E2")
    assert names.check_output_set("outputs", None, 3) == names.all_outputs(3)
    assert names.check_output_set("outputs", ["gripper", "theta1"], 3) == ("theta1", "gripper")
    with pytest.raises(ValueError, match="faults: unknown fault 'A4'"):
        names.check_faults_names("faults", ["A4"], 3)
    with pytest.raises(ValueError, match="outputs: unknown output 'elbow'"):
        names.check_output_set("outputs", "theta1,elbow", 3)


def test_onset_tol_and_window_checks():
    assert names.check_onset(0.4) == 0.4 and names.check_tol(1e-3) == 1e-3
    for bad in (-0.1, np.nan, np.inf):
        with pytest.raises(ValueError, match="onset"):
            names.check_onset(bad)
    for bad in (0.0, 1.0, np.nan):
        with pytest.raises(ValueError, match="tol"):
            names.check_tol(bad)
    t = np.arange(10) * 0.1
    np.testing.assert_array_equal(names.window_mask(t, (0.2, 0.5)), (t >= 0.2) & (t < 0.5))  # t0 <= t < t1
    assert names.window_mask(t, None).all()
    with pytest.raises(ValueError, match=r"window must be \(t0, t1\) in s with t0 < t1"):
        names.window_mask(t, (0.5, 0.2))
    with pytest.raises(ValueError, match="holds no sample of the run"):
        names.window_mask(t, (2.0, 3.0))
