"""The sensitivity-matrix method (paper, section 5): forward-mode sensitivities against central
finite differences, the structural isolability result, the output selection, inverse
sensitivity and ``jaxfdi sensitivity``."""

import dataclasses
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import sensitivity as S
from jaxfdi.cli import main
from jaxfdi.core.arm import Arm
from jaxfdi.sim.loop import Features, rollout
from jaxfdi.sim.run import cast_floats

ALL = ("theta1", "theta2", "theta3", "gripper")
ENCODERS = ("theta1", "theta2", "theta3")
AE = ("A1", "A2", "A3", "E1", "E2", "E3")


@pytest.fixture(scope="module")
def subsets():
    """Every output set of the default move (the CLI's default horizon: it shares the programs)."""
    return S.output_sensitivities()


@functools.partial(jax.jit, static_argnames="n_steps")
def recorded(arm, params, scen, n_steps):
    _, sig = rollout(arm, params, scen, n_steps, True, Features(noise=False, sensors=True))
    return sig


def test_forward_mode_equals_central_finite_differences():
    n_steps = 400
    arm = Arm()
    base = S.nominal_scenario(arm, onset=0.15)
    other = S.nominal_scenario(arm, theta_goal=np.array([1.4, 0.3, 1.2]), onset=0.2)
    scen = jax.tree_util.tree_map(lambda a, b: np.stack([a, b]), base, other)  # a (2,) batch
    sens = S.sensitivity_matrix(scen, n_steps=n_steps)  # every output, composed from two runs
    assert sens.outputs.shape == (2, n_steps, 5, 8) and sens.residuals.shape == (2, n_steps, 5, 8)
    assert sens.residual_names == ("x_c1_1", "x_c1_2", "x_c1_3", "r_gx", "r_gy")
    assert sens.output_names == ("theta1", "theta2", "theta3", "X_gx", "X_gy")
    # central differences of the recorded signals, every parameter +-h in one batch
    n_par = 8
    # h = 1e-6 (k, rad, m): truncation ~ (h n)^2 for the sticking level (it compounds per step) and rounding ~ eps / h, both < 1e-8
    steps = np.full(8, 1e-6)
    p = np.concatenate([np.diag(steps), -np.diag(steps)])  # (16, 8): +h then -h
    rows = np.repeat(np.arange(2), 2 * n_par)
    batch = jax.tree_util.tree_map(lambda x: np.asarray(x)[rows], scen)
    batch = S.perturbed(batch, np.tile(p, (2, 1)), 3)
    params = jaxfdi.sim.params.with_outputs(jaxfdi.default_params(), ALL)
    sig = jax.device_get(recorded(cast_floats(arm, jnp.float64), cast_floats(params, jnp.float64), cast_floats(batch, jnp.float64), n_steps))
    for name, ours in (
        ("measured", sens.outputs[..., :3, :]),
        ("gripper", sens.outputs[..., 3:, :]),
        ("x_c1", sens.residuals[..., :3, :]),
        ("gripper_residual", sens.residuals[..., 3:, :]),
    ):
        x = np.asarray(sig[name]).reshape(2, 2, n_par, n_steps, -1)  # scenario, sign, parameter, N, k
        fd = np.moveaxis((x[:, 0] - x[:, 1]) / (2 * steps[None, :, None, None]), 1, -1)  # (2, N, k, 8)
        # relative to each scenario's column maximum; a structurally zero column (an actuator in
        # r_g: ~1e-17 here, rounding noise ~1e-10 in the differences) against 1e-3 of the largest
        scale = np.max(np.abs(ours), axis=(1, 2), keepdims=True)
        scale = np.maximum(scale, 1e-3 * np.max(scale, axis=-1, keepdims=True))
        err = np.abs(fd - ours) / scale
        assert err.max() < 1e-6, (name, err.max())


def test_composed_output_sets_equal_a_run_with_those_outputs(subsets):
    s = ("theta2", "gripper")
    direct = S.output_sensitivities(subsets=[s], direct=True)[s]
    composed = subsets[s]
    assert direct.residual_names == composed.residual_names == ("x_c1_2", "r_gx", "r_gy")
    for field in ("residuals", "outputs", "nominal_residuals"):
        a, b = getattr(direct, field), getattr(composed, field)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * max(1.0, np.abs(a).max()), err_msg=field)


def test_encoders_alone_leave_actuator_and_encoder_of_a_joint_ambiguous(subsets):
    sens = subsets[ENCODERS]
    sig = S.signature_matrix(sens)
    assert sens.residual_names == ("x_c1_1", "x_c1_2", "x_c1_3")
    assert S.ambiguous_pairs(sig, sens.fault_names) == [("A1", "E1"), ("A2", "E2"), ("A3", "E3")]
    assert S.undetectable(sig, sens.fault_names) == ["Gx", "Gy"]  # no gripper: never seen
    iso = S.isolability(sig)
    for i in range(3):
        assert iso[i, i] and iso[3 + i, 3 + i]  # each detectable ...
        assert not iso[i, 3 + i]  # ... but not told apart: ambiguous, not mis-isolated
        assert iso[i, (i + 1) % 3] and iso[i, 3 + (i + 1) % 3]  # other joints are


def test_with_the_gripper_every_single_actuator_and_encoder_fault_is_isolable(subsets):
    sens = subsets[ALL]
    sig = S.signature_matrix(sens)
    names = sens.fault_names
    assert S.ambiguous_pairs(sig, names) == [] and S.undetectable(sig, names) == []
    assert S.isolable_faults(sig, names) == list(names)
    col = dict(zip(names, sig.T))
    rows = list(sens.residual_names)
    # actuator: x_c1 of its joint only (encoders and gripper both see the real joint)
    assert [rows[i] for i in np.flatnonzero(col["A2"])] == ["x_c1_2"]
    # encoder: x_c1 of its joint and r_g along J_i; gripper bias: its own component of r_g
    assert [rows[i] for i in np.flatnonzero(col["E3"])] == ["x_c1_3", "r_gx", "r_gy"]
    assert [rows[i] for i in np.flatnonzero(col["Gx"])] == ["r_gx"] and [rows[i] for i in np.flatnonzero(col["Gy"])] == ["r_gy"]
    index = S.isolability_index(sens)
    assert 10 < index.angle <= 90 and np.isfinite(index.condition) and index.pair is not None
    assert S.isolability_index(subsets[ENCODERS], faults=["Gx", "A1"]).angle == 0.0  # Gx leaves no trace


def test_select_outputs_needs_the_gripper_for_actuators_and_encoders(subsets):
    sel = S.select_outputs(AE, sensitivities=subsets)
    assert sel.outputs == ALL and sel.faults == AE
    assert ("A1", "x_c1_1") in sel.pairs and ("E1", "r_gx") in sel.pairs and ("A1", "r_gx") not in sel.pairs
    assert len(sel.candidates) == 15 and sum(c.isolates for c in sel.candidates) == 1
    # actuators alone: three outputs suffice (the encoders, or two of them and the gripper)
    sel = S.select_outputs(["A1", "A2", "A3"], sensitivities=subsets)
    assert len(sel.outputs) == 3
    best = [c for c in sel.candidates if c.isolates and len(c.outputs) == 3]
    assert sel.index.angle == pytest.approx(max(c.angle for c in best))
    assert S.select_outputs(["Gx"], sensitivities=subsets).outputs == ("gripper",)


def test_select_outputs_refuses_what_no_output_set_can_do():
    # joint 1 does not move: a sticking actuator 1 leaves no trace in any output
    still = S.nominal_scenario(theta_goal=np.array([np.pi / 10, 1.1, 1.1]))
    with pytest.raises(ValueError, match=r"faults: no set of measured outputs isolates A1, E2: A1 leaves no trace"):
        S.select_outputs(["A1", "E2"], still)


def test_bad_input_names_the_field(subsets):
    with pytest.raises(ValueError, match="outputs: unknown output 'theta9'"):
        S.sensitivity_matrix(outputs=["theta9"])
    with pytest.raises(ValueError, match="faults: unknown fault 'A7'"):
        S.sensitivity_matrix(faults="A1,A7")
    with pytest.raises(ValueError, match="faults: unknown fault 'X'"):
        S.select_outputs(["X"], sensitivities=subsets)
    with pytest.raises(ValueError, match="onset"):
        S.sensitivity_matrix(onset=float("nan"))
    with pytest.raises(ValueError, match="tol"):
        S.signature_matrix(subsets[ALL], tol=float("nan"))
    with pytest.raises(ValueError, match="window"):
        S.rms_matrix(subsets[ALL], window=(0.5, 0.2))
    with pytest.raises(ValueError, match="n_steps"):
        S.sensitivity_matrix(n_steps=0)
    sens = subsets[ALL]
    bad = np.array(sens.nominal_residuals)
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="observed must be finite"):
        S.inverse_sensitivity(sens, bad)
    with pytest.raises(ValueError, match="observed must have shape"):
        S.inverse_sensitivity(sens, bad[:10])


def test_inverse_sensitivity_recovers_small_faults_from_a_simulated_run(subsets):
    sens = subsets[ALL]
    params = jaxfdi.default_params(outputs=ALL)
    injected = {"A2": 1e-3, "E3": 1e-3, "Gx": 2e-3}
    faulty = S.with_faults(S.nominal_scenario(), injected)
    _, traj = jaxfdi.simulate(faulty, params=params, n_steps=len(sens.t), record=True, dtype=jnp.float64)
    est = S.inverse_sensitivity(sens, traj)
    got = dict(zip(est.fault_names, est.estimate))
    assert got["E3"] == pytest.approx(1e-3, rel=1e-3) and got["Gx"] == pytest.approx(2e-3, rel=1e-3)
    assert got["A2"] == pytest.approx(1e-3, rel=1e-2)  # a sticking level compounds per step: linear for small k only
    for f in ("A1", "A3"):
        assert abs(got[f]) < 1e-6
    for f in ("E1", "E2", "Gy"):
        assert abs(got[f]) < 1e-5
    assert est.rank == 8 and est.residual_rms < 1e-2 * est.deviation_rms
    # the nominal run itself: nothing to explain
    zero = S.inverse_sensitivity(sens, sens.nominal_residuals)
    assert np.abs(zero.estimate).max() == 0.0


def test_cli_sensitivity_json_and_bad_outputs(capsys, tmp_path):
    code = main(["sensitivity", "--outputs", "theta1,theta2,theta3", "--faults", ",".join(AE), "--json", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    d = json.loads(captured.out)
    assert d["outputs"] == list(ENCODERS) and d["faults"] == list(AE)
    assert d["ambiguous_pairs"] == [["A1", "E1"], ["A2", "E2"], ["A3", "E3"]] and d["isolable"] == []
    assert d["selection"]["outputs"] == list(ALL) and ["E2", "r_gy"] in d["selection"]["pairs"]
    assert (
        d["measured"] == list(ENCODERS) and np.shape(d["output_rms"]) == (3, 6) and d["output_rms"][0][3] > 0.1
    )  # theta1 reads E1 (until the loop brings it back)
    assert np.shape(d["signature"]) == (3, 6) and (tmp_path / "sensitivity.png").stat().st_size > 1000
    code = main(["sensitivity", "--outputs", "theta1,elbow", "--no-plot"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: --outputs: unknown output 'elbow'")
    assert main(["sensitivity", "--faults", "A1,Z2", "--no-plot"]) == 2
    assert "error: --faults: unknown fault 'Z2'" in capsys.readouterr().err
    assert main(["sensitivity", "--inject", "E2=nan", "--no-plot"]) == 2
    assert "error: --inject E2: the value must be finite" in capsys.readouterr().err


def test_cli_sensitivity_table_and_inverse_estimate(capsys):
    code = main(["sensitivity", "--inject", "E1=1e-3", "--no-plot"])
    out = capsys.readouterr().out
    assert code == 0
    assert "ambiguous pairs: none" in out and "theta1+theta2+theta3+gripper" in out
    assert "E1: x_c1_1, r_gx, r_gy" in out and "E1  true +0.001  estimate +0.001 rad" in out


def test_sensitivity_dataclass_takes_fault_columns(subsets):
    sens = subsets[ALL].take_faults(["E2", "A1"])
    assert sens.fault_names == ("E2", "A1") and sens.residuals.shape[-1] == 2
    np.testing.assert_array_equal(sens.residuals[..., 1], subsets[ALL].residuals[..., 0])
    with pytest.raises(ValueError, match="faults: unknown fault 'Q'"):
        sens.take_faults(["Q"])
    assert dataclasses.replace(sens).n_joints == 3
