"""Structural fault isolability of the arm's FDI structure (paper section 5, fig. 2 and 6):
the Fault Diagnosis Toolbox's analysis of the model agrees with the hand-derived signatures
(tests/structural_reference.py), and both give the paper's result: with the encoders alone an
actuator and an encoder fault of the same joint cannot be told apart; with the gripper sensor
every single actuator and encoder fault is isolable."""

import numpy as np
import pytest
import structural_reference as sr

AE = [sr.FAULTS.index(f) for f in ("A1", "A2", "A3", "E1", "E2", "E3")]
G = sr.FAULTS.index("G")
CONFIGS = pytest.mark.parametrize("gripper", [False, True], ids=["encoders", "encoders+gripper"])


def idx(name):
    return sr.FAULTS.index(name)


def check_shape(iso):
    assert iso.shape == (7, 7) and iso.dtype == bool
    assert np.array_equal(iso, iso.T) and not iso.diagonal().any()


# --- the hand-derived result (no toolbox needed) ---------------------------------------------


@CONFIGS
def test_hand_signatures(gripper):
    names, S = sr.hand_signatures(gripper)
    assert names == (("xc1_1", "xc1_2", "xc1_3") + (("r_g",) if gripper else ()))
    assert S.shape == (len(names), 7) and S.dtype == bool
    for i in range(1, 4):
        assert set(np.array(sr.FAULTS)[S[i - 1]]) == {f"A{i}", f"E{i}"}
    if gripper:
        assert set(np.array(sr.FAULTS)[S[3]]) == {"E1", "E2", "E3", "G"}
    else:
        assert not S[:, G].any()


@CONFIGS
def test_structural_result(gripper):
    iso = sr.hand_isolability(gripper)
    check_shape(iso)
    for i in range(1, 4):
        assert iso[idx(f"A{i}"), idx(f"E{i}")] == gripper
        for j in range(1, 4):
            if i != j:
                assert iso[idx(f"A{i}"), idx(f"A{j}")] and iso[idx(f"E{i}"), idx(f"E{j}")] and iso[idx(f"A{i}"), idx(f"E{j}")]
    if gripper:
        assert iso.sum() == 7 * 6  # every pair, G included
    else:
        assert not iso[G].any()  # undetectable
        assert iso[np.ix_(AE, AE)].sum() == 6 * 6 - 6 - 6  # all but the diagonal and the three A_i/E_i pairs


def test_hand_incidence():
    X, F, Z = sr.hand_incidence(True)
    assert X.shape == (17, 12) and F.shape == (17, 7) and Z.shape == (17, 8)
    assert (X == 3).sum() == 6 and (X == 2).sum() == 6  # six differential constraints
    assert F[:, G].sum() == 2 and (F[:, :G].sum(axis=0) == 1).all()
    # redundancy (equations - unknowns, the structural rank is full): 3 encoders, +2 gripper
    assert X.shape[0] - X.shape[1] == 5 and sr.hand_incidence(False)[0].shape == (15, 12)


# --- the toolbox -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fdt():
    return pytest.importorskip("faultdiagnosistoolbox")


@CONFIGS
def test_toolbox_model_is_the_hand_incidence(fdt, gripper):
    model = sr.toolbox_model(gripper)
    X, F, Z = sr.hand_incidence(gripper)
    assert np.array_equal(model.X, X) and np.array_equal(model.F, F) and np.array_equal(model.Z, Z)
    assert model.srank() == len(sr.unknowns())
    assert model.Redundancy() == (5 if gripper else 3)
    assert model.IsPSO()  # every equation takes part in a test


@CONFIGS
@pytest.mark.parametrize("causality", sr.CAUSALITIES)
def test_toolbox_equals_hand(fdt, gripper, causality):
    iso = sr.toolbox_isolability(gripper, causality)
    check_shape(iso)
    assert np.array_equal(iso, sr.hand_isolability(gripper))  # G included
    im = sr.toolbox_im(gripper, causality)
    assert np.array_equal(im[np.ix_(AE, AE)], im[np.ix_(AE, AE)].T)  # the toolbox's is symmetric over A/E here


@CONFIGS
def test_toolbox_structural_result(fdt, gripper):
    iso = sr.toolbox_isolability(gripper)
    for i in range(1, 4):
        assert iso[idx(f"A{i}"), idx(f"E{i}")] == gripper
        for j in range(1, 4):
            if i != j:
                assert iso[idx(f"A{i}"), idx(f"A{j}")]
    if gripper:
        assert iso[np.ix_(AE, AE)].sum() == 6 * 5


@CONFIGS
def test_residuals_are_tests_of_the_model(fdt, gripper):
    """The observers are the toolbox's MSO sets of one joint; ``r_g`` is a PSO set (its two
    components MSOs); the toolbox's FSM of them is the hand signature matrix."""
    model = sr.toolbox_model(gripper)
    msos = sr.toolbox_msos(gripper)
    assert len(msos) == (31 if gripper else 3)
    for name, eqs in sr.residual_equations(gripper):
        assert model.IsPSO(sr.equation_index(gripper, eqs))
        if name.startswith("xc1_"):
            assert tuple(sorted(eqs)) in msos
    assert np.array_equal(sr.toolbox_signatures(gripper), sr.hand_signatures(gripper)[1])


@CONFIGS
def test_minimal_set_needs_exoneration(fdt, gripper):
    """Without exoneration (the toolbox's FSM analysis), the minimal set {x_c1, r_g} does not
    isolate A_i from E_i even with the gripper: every residual that fires on A_i also fires on
    E_i. The full model has tests that do (X_g against the model's angle), and the project's
    logic uses r_g's silence."""
    iso = sr.toolbox_isolability_minimal(gripper)
    assert np.array_equal(iso, sr.isolability_from_signatures(sr.hand_signatures(gripper)[1], exoneration=False))
    for i in range(1, 4):
        assert not iso[idx(f"A{i}"), idx(f"E{i}")]
    if gripper:
        directional = sr.toolbox_model(gripper).IsolabilityAnalysisArrs([sr.equation_index(gripper, e) for _, e in sr.residual_equations(gripper)])
        assert directional[idx("E1"), idx("A1")] == 0 and directional[idx("A1"), idx("E1")] == 1  # E_i from A_i only


def test_split_gripper_fault_same_result(fdt):
    """fG in both gripper equations (what Lint objects to) or fGx/fGy one each: same A/E result."""
    im = np.asarray(sr.toolbox_model(True, split_gripper_fault=True).IsolabilityAnalysis())
    assert im.shape == (8, 8)
    assert np.array_equal(im[:6, :6], sr.toolbox_im(True)[np.ix_(AE, AE)])
    assert np.array_equal(im, np.eye(8, dtype=im.dtype))


# --- jaxfdi's own structural result, from its sensitivity matrices ---------------------------


@pytest.fixture(scope="module")
def jaxfdi_isolability():
    """``jaxfdi.sensitivity``'s isolability over FAULTS (the gripper bias G as Gx and Gy
    together) for the encoders and for the encoders with the gripper, on the default move."""
    from jaxfdi import sensitivity

    sets = {False: ("theta1", "theta2", "theta3"), True: ("theta1", "theta2", "theta3", "gripper")}
    sens = sensitivity.output_sensitivities(subsets=list(sets.values()), n_steps=1200)
    out = {}
    for gripper, outputs in sets.items():
        s = sens[outputs]
        sig = sensitivity.signature_matrix(s)
        cols = {f: sig[:, s.fault_names.index(f)] for f in sr.FAULTS if f != "G"}
        cols["G"] = sig[:, s.fault_names.index("Gx")] | sig[:, s.fault_names.index("Gy")]
        iso = sensitivity.isolability(np.stack([cols[f] for f in sr.FAULTS], axis=1))
        np.fill_diagonal(iso, False)
        out[gripper] = iso
    return out


@CONFIGS
def test_jaxfdi_sensitivities_give_the_toolbox_isolability(fdt, jaxfdi_isolability, gripper):
    # the sensitivity-matrix method (forward-mode derivatives through the simulator) and the
    # toolbox's structural analysis of the model agree on every fault pair, G included
    np.testing.assert_array_equal(jaxfdi_isolability[gripper], sr.toolbox_isolability(gripper))
