"""``jaxfdi.io``: params files round-trip every model and generator, and older formats load."""

import json

import jax
import numpy as np
import pytest

import jaxfdi
from jaxfdi import io
from jaxfdi.dynamics import rigid_arm

PARAMS = jaxfdi.default_params(k_r=20.0, k_i=200.0, threshold=0.6, effort_gain=0.0)  # explicit: the defaults may be re-tuned
GENERATORS = ("observer", "momentum", "kalman", "imm", "parity")  # the generators of the servo model


def test_rigid_model_params_file_round_trip(tmp_path):
    params = jaxfdi.default_params(model=rigid_arm(gravity=0.0, substeps=2))
    path = jaxfdi.io.save_params(tmp_path / "p.json", params)
    back = jaxfdi.io.load_params(path)
    assert back.observer.model.substeps == 2 and float(back.observer.model.gravity) == 0.0
    np.testing.assert_array_equal(back.observer.model.masses, params.observer.model.masses)


def test_format_1_params_files_load_as_a_fixed_threshold(tmp_path):
    io.save_params(tmp_path / "p.json", PARAMS)
    data = json.loads((tmp_path / "p.json").read_text())
    det = data["params"]["detector"]
    del det["effort_gain"], det["effort_pole"]
    det["excite_tol"] = 0.02  # format 1 had it; it is dropped
    data["format"] = "jaxfdi-params-1"
    (tmp_path / "old.json").write_text(json.dumps(data))
    p = io.load_params(tmp_path / "old.json")
    np.testing.assert_array_equal(p.detector.effort_gain, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(p.detector.threshold, PARAMS.detector.threshold)


@pytest.mark.parametrize("name", GENERATORS)
def test_params_files_carry_the_generator(tmp_path, name):
    params = jaxfdi.default_params(generator=name)
    path = jaxfdi.io.save_params(tmp_path / "p.json", params)
    back = jaxfdi.io.load_params(path)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(params)
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(back)):
        np.testing.assert_array_equal(a, b)
    if name == "observer":
        return
    data = jaxfdi.io.read_json(path, "params file")
    data["params"]["generator"]["name"] = "luenberger"
    jaxfdi.io.save_json(tmp_path / "bad.json", data)
    with pytest.raises(ValueError, match="unknown residual generator 'luenberger'"):
        jaxfdi.io.load_params(tmp_path / "bad.json")
    data["params"]["generator"] = {"name": name}
    jaxfdi.io.save_json(tmp_path / "bad.json", data)
    with pytest.raises(ValueError, match="'generator' needs fields"):
        jaxfdi.io.load_params(tmp_path / "bad.json")


def test_params_from_a_dict_equal_the_file_and_name_their_source():
    data = dict(format=io.PARAMS_FORMAT, params=io.params_to_dict(PARAMS))
    back = io.params_from_dict(json.loads(json.dumps(data)), "step tune_parity")  # through JSON, as a step keeps it
    for a, b in zip(jax.tree_util.tree_leaves(PARAMS), jax.tree_util.tree_leaves(back), strict=True):
        np.testing.assert_array_equal(a, b)
    data["params"]["dt"] = -1.0
    with pytest.raises(ValueError, match=r"params file step tune_parity: params.dt \(sample time\) must be a finite number > 0"):
        io.params_from_dict(data, "step tune_parity")
