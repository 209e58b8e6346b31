"""``jaxfdi.sweep.chunks``: a chunk's scenarios are a pure function of the spec; factors map onto
scenario fields; sweeps without the newer factors draw the scenarios they always drew."""

import jax
import numpy as np
import pytest

import jaxfdi
from jaxfdi import io
from jaxfdi import sweep as sw
from sweep.cases import SMALL_ODD, write


def test_chunks_are_deterministic_and_cells_get_their_grid_values(tmp_path):
    spec = sw.load_sweep(write(tmp_path, SMALL_ODD))
    s1, _, c1 = sw.chunk_scenarios(spec, 2)
    sw.chunk_scenarios(spec, 0)  # another chunk in between changes nothing
    s2, _, c2 = sw.chunk_scenarios(spec, 2)
    for a, b in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(s2)):
        np.testing.assert_array_equal(a, b)
    assert c1.keys() == c2.keys() and all(np.array_equal(c1[k], c2[k]) for k in c1)
    # cell = scenario index mod 6; fault axis first, onset second (C order)
    np.testing.assert_array_equal(c1["cell"], np.arange(32, 42) % 6)
    onsets = np.array([0.1, 0.2, 0.3])
    np.testing.assert_array_equal(s1.onset, onsets[c1["cell"] % 3])
    np.testing.assert_array_equal(s1.fault, np.array([[0, 1, 0], [1, 0, 1.0]])[c1["cell"] // 3])
    assert np.all((s1.move_duration >= 0.3) & (s1.move_duration <= 0.5))
    assert np.all(np.abs(s1.theta_goal - s1.theta_start) >= 0.2 - 1e-12)  # min_move default
    # a different seed gives different scenarios
    other = sw.load_sweep(write(tmp_path, SMALL_ODD.replace("seed = 7", "seed = 8"), "b.toml"))
    assert not np.array_equal(sw.chunk_scenarios(other, 2)[0].theta_start, s1.theta_start)


def test_blocking_angle_and_target_mappings(tmp_path):
    text = """
[sweep]
samples = 3
[scenario]
fault = [[1, 0, 0], [0, 0, 1]]
blocking_angle = [0.0, 0.7, 1.5]
target_x = [1.2, 3.0]
target_y = 1.3
"""
    spec = sw.load_sweep(write(tmp_path, text))
    scen, _, cols = sw.chunk_scenarios(spec, 0)
    k = scen.fault > 0
    np.testing.assert_array_equal(scen.theta_start[k], cols["blocking_angle"])  # faulty joint starts at the angle
    np.testing.assert_array_equal(scen.onset, 0.0)  # ... blocked from t = 0
    tips = np.asarray(jaxfdi.forward_kinematics(jaxfdi.Arm(), scen.theta_goal))
    near = cols["target_x"] == 1.2
    assert np.all(cols["target_reachable"][near]) and not np.any(cols["target_reachable"][~near])
    np.testing.assert_allclose(tips[near], np.broadcast_to([1.2, 1.3], tips[near].shape), atol=1e-9)
    assert np.all(np.linalg.norm(tips[~near] - [3.0, 1.3], axis=1) > 0.5)  # (3, 1.3) is out of reach: nearest point


def test_sensor_faults_stuck_gripper_and_outputs_over_a_params_file(tmp_path):
    text = """
[sweep]
samples = 2
outputs = "gripper, theta2"
params_file = "p.json"
[scenario]
fault = [0, 0, 0]
onset = 0.4
encoder_stuck = [[1, 0, 0], [0, 0, 1]]
encoder_drift = [0, 0.1, 0]
gripper_bias_x = [0.0, 0.003]
gripper_bias_y = -0.002
[params]
wait = [0, 10]
"""
    io.save_params(tmp_path / "p.json", jaxfdi.default_params())
    spec = sw.load_sweep(write(tmp_path, text))
    scen, params, cols = sw.chunk_scenarios(spec, spec.chunks_per_param_cell)  # the second params cell
    assert params.diagnosis.outputs == ("theta2", "gripper") and int(params.diagnosis.wait) == 10
    assert sw.cell_params(spec, 0).diagnosis.outputs == ("theta2", "gripper") and int(sw.cell_params(spec, 0).diagnosis.wait) == 0
    np.testing.assert_array_equal(scen.sensor.stuck, np.array([[1, 0, 0], [0, 0, 1]], bool)[cols["cell"] % 4 // 2])
    np.testing.assert_array_equal(scen.sensor.drift[:, 1], 0.1)
    np.testing.assert_array_equal(scen.sensor.onset, 0.4)  # by default the sensor faults start at the actuator onset
    np.testing.assert_array_equal(scen.sensor.gripper_onset, 0.4)
    np.testing.assert_array_equal(scen.sensor.gripper_bias, np.stack([np.array([0.0, 0.003])[cols["cell"] % 2], np.full(len(cols["cell"]), -0.002)], -1))
    # an explicit sensor onset; inf: the sensors stay healthy
    spec = sw.load_sweep(write(tmp_path, text.replace("onset = 0.4", "onset = 0.4\nsensor_onset = [0.25, inf]"), "b.toml"))
    scen, _, cols = sw.chunk_scenarios(spec, 0)
    np.testing.assert_array_equal(scen.sensor.onset[:, 0], cols["sensor_onset"])
    np.testing.assert_array_equal(scen.onset, 0.4)


def scenario_digest(leaves, cols) -> str:
    """sha256 of a chunk's scenario leaves and input columns, rounded to 1e-9 (so a last-bit
    difference of ``exp`` between machines cannot change it)."""
    import hashlib

    h = hashlib.sha256()
    for x in list(leaves) + [cols[k] for k in sorted(cols)]:
        h.update(np.round(np.asarray(x, np.float64), 9).tobytes())
    h.update(",".join(sorted(cols)).encode())
    return h.hexdigest()[:16]


# the coupled plant, random payloads and a gravity grid, tip targets (exact IK)
RIGID_SMALL = """
[sweep]
seed = 4
samples = 5
steps = 300
chunk_size = 8
plant = "rigid"
[scenario]
fault = [[1, 0, 0], [0, 0.5, 1]]
payload = {low = 0.0, high = 2.0}
gravity = [0.0, 9.81]
target_x = {low = 0.8, high = 1.6}
target_y = 0.9
onset_fraction = {low = 0.2, high = 0.6}
"""

# SMALL_ODD's and RIGID_SMALL's chunks, computed with the sweep code from before the section-5
# factors entered it (the shipped sweeps were checked the same way, every leaf and column equal)
BASELINE_DIGESTS = dict(
    SMALL_ODD=["b06887713b2f5651", "c148e13c226d73b4", "3640ae8fbdc5a34a"],
    RIGID_SMALL=["b6ada8502c4ffed1", "779e41c0d185cde7", "0c26be42711ad5bb"],
)


@pytest.mark.parametrize("name", sorted(BASELINE_DIGESTS))
def test_sweeps_without_the_new_factors_draw_the_scenarios_they_always_drew(tmp_path, name):
    # the new factors take no random number and change no field unless a sweep uses them
    spec = sw.load_sweep(write(tmp_path, globals()[name]))
    digests = []
    for c in range(spec.n_chunks):
        scen, _, cols = sw.chunk_scenarios(spec, c)
        digests.append(scenario_digest(jax.tree_util.tree_leaves(scen), cols))
    assert digests == BASELINE_DIGESTS[name]
