"""``jaxfdi.data.bags``: ROS 2 bags (sqlite3 and MCAP) that the test writes with ``rosbags``
itself read back as recordings by the documented topic and field conventions; bad bags refused."""

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from jaxfdi.data import load_bag, load_recording, load_recordings

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
DT_NS = 1_000_000  # 1 kHz
T0 = 1_700_000_000 * 1_000_000_000  # an epoch time, as a robot's clock gives
N = 40
NAMES = ["shoulder", "elbow", "wrist"]


def angles(i):
    return np.array([0.01 * i, -0.02 * i, 0.5])


def commands(i):
    return np.array([1.0 + i, 2.0 - i, 0.1 * i])


def header(ns):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")


def joint_state(ns, position, effort=(), names=NAMES, stamp=True):
    msg = T["sensor_msgs/msg/JointState"]
    return msg(
        header=header(ns if stamp else 0),
        name=list(names),
        position=np.ascontiguousarray(position, float),
        velocity=np.array([], float),
        effort=np.ascontiguousarray(effort, float),
    )


def write_bag(path, storage="sqlite3", *, efforts=True, array_commands=False, gripper=False, shuffle_names=False, jitter=None, stamp=True):
    """A bag of N joint states at 1 kHz (positions ``angles``; efforts ``commands`` unless
    ``array_commands`` puts them on /cmd as Float64MultiArray, logged 0.3 ms before each state)."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=8, storage_plugin=plugin) as w:
        js = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=STORE)
        cmd = w.add_connection("/cmd", "std_msgs/msg/Float64MultiArray", typestore=STORE) if array_commands else None
        grip = w.add_connection("/gripper", "geometry_msgs/msg/PointStamped", typestore=STORE) if gripper else None
        for i in range(N):
            ns = T0 + i * DT_NS + (0 if jitter is None else int(jitter[i]))
            if cmd is not None:
                arr = T["std_msgs/msg/Float64MultiArray"](layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=commands(i))
                w.write(cmd, ns - 300_000, STORE.serialize_cdr(arr, arr.__msgtype__))
            if grip is not None:
                pt = T["geometry_msgs/msg/PointStamped"](header=header(ns), point=T["geometry_msgs/msg/Point"](x=0.1 * i, y=0.2, z=0.0))
                w.write(grip, ns, STORE.serialize_cdr(pt, pt.__msgtype__))
            names, pos, eff = NAMES, angles(i), commands(i) if efforts else ()
            if shuffle_names and i % 2:  # another order in every other message: joints go by name
                names, pos = NAMES[::-1], pos[::-1]
                eff = eff[::-1] if efforts else ()
            msg = joint_state(ns, pos, eff, names, stamp)
            w.write(js, ns + 50_000, STORE.serialize_cdr(msg, msg.__msgtype__))
    return path


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_joint_states_with_efforts_load_by_the_conventions(tmp_path, storage):
    bag = write_bag(tmp_path / "bag", storage, shuffle_names=True)
    rec = load_recording(bag, command="tau")
    i = np.arange(N)
    np.testing.assert_array_equal(rec.y, np.stack([angles(k) for k in i]))
    np.testing.assert_array_equal(rec.tau, np.stack([commands(k) for k in i]))
    assert rec.u is None and rec.x_g is None and rec.source == str(bag)
    assert rec.dt == pytest.approx(1e-3, rel=1e-9) and float(rec.start) == pytest.approx(T0 * 1e-9, abs=1e-6)


def test_a_bare_mcap_file_loads_too(tmp_path):
    bag = write_bag(tmp_path / "bag", "mcap")
    mcap = next(bag.glob("*.mcap"))
    rec = load_recording(mcap)  # command "u": the efforts read as V
    np.testing.assert_array_equal(rec.u[5], commands(5))


def test_commands_on_their_own_topic_are_held_and_the_gripper_read(tmp_path):
    bag = write_bag(tmp_path / "bag", efforts=False, array_commands=True, gripper=True)
    rec = load_bag(bag, command_topic="/cmd", gripper_topic="/gripper", joints=NAMES[::-1])
    i = np.arange(N)
    # columns in the order asked for; the command logged 0.3 ms before each state holds at it
    np.testing.assert_array_equal(rec.y, np.stack([angles(k)[::-1] for k in i]))
    np.testing.assert_array_equal(rec.u, np.stack([commands(k) for k in i]))  # Float64MultiArray: in the order of joints
    np.testing.assert_array_equal(rec.x_g, np.c_[0.1 * i, np.full(N, 0.2)])


def test_without_header_stamps_the_logged_time_is_used(tmp_path):
    bag = write_bag(tmp_path / "bag", stamp=False)
    rec = load_bag(bag)
    assert float(rec.start) == pytest.approx((T0 + 50_000) * 1e-9, abs=1e-6) and len(rec.t) == N


def test_jittery_stamps_are_resampled(tmp_path):
    jitter = np.random.default_rng(1).uniform(-50_000, 50_000, N)  # +-5 % of the sample time
    bag = write_bag(tmp_path / "bag", jitter=jitter)
    rec = load_bag(bag)
    stamps = T0 + np.arange(N) * DT_NS + jitter.astype(np.int64)
    t = (stamps - stamps[0]) * 1e-9
    step = (t[-1] - t[0]) / (N - 1)  # the mean step
    assert rec.dt == pytest.approx(step, rel=1e-12)
    grid = np.arange(len(rec.t)) * step
    np.testing.assert_allclose(rec.y[:, 0], np.interp(grid, t, 0.01 * np.arange(N)), atol=1e-12)


def test_bad_bags_say_what_is_wrong(tmp_path):
    bag = write_bag(tmp_path / "bag", "mcap")
    with pytest.raises(ValueError, match=rf"^{bag}: no topic '/arm/joint_states' in the bag \(its topics: /joint_states\)"):
        load_bag(bag, joint_topic="/arm/joint_states")
    with pytest.raises(ValueError, match=rf"^{bag}: no topic '/cmd' in the bag"):
        load_bag(bag, command_topic="/cmd")
    with pytest.raises(ValueError, match="has no joint 'gripper_finger'"):
        load_bag(bag, joints=["shoulder", "gripper_finger"])
    with pytest.raises(ValueError, match=r"command must be 'u' \(V\) or 'tau' \(N m\)"):
        load_bag(bag, command="torque")
    mcap = next(bag.glob("*.mcap"))
    raw = mcap.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) * 2 // 3])
    with pytest.raises(ValueError, match=rf"^{cut}: cannot be read as a ROS bag, truncated or damaged\?"):
        load_recording(cut)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match=rf"^{empty}: the file is empty"):
        load_recording(empty)
    with pytest.raises(ValueError, match="no such file or bag folder"):
        load_bag(tmp_path / "none.mcap")
    with Writer(tmp_path / "silent", version=8) as w:  # the topic is there, its messages are not
        w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=STORE)
    with pytest.raises(ValueError, match=r"silent: no messages on topic '/joint_states'"):
        load_bag(tmp_path / "silent")


def test_bags_without_commands_or_of_the_wrong_type(tmp_path):
    plain = write_bag(tmp_path / "plain", efforts=False)
    with pytest.raises(ValueError, match=r"message 0 on '/joint_states' has no effort values; name the topic that carries the commands"):
        load_bag(plain)
    mixed = write_bag(tmp_path / "mixed", efforts=False, array_commands=True, gripper=True)
    with pytest.raises(ValueError, match=r"topic '/gripper' carries geometry_msgs/msg/PointStamped, not sensor_msgs/msg/JointState"):
        load_bag(mixed, joint_topic="/gripper")
    with pytest.raises(ValueError, match=r"commands on '/gripper' are geometry_msgs/msg/PointStamped; expected"):
        load_bag(mixed, command_topic="/gripper")
    with pytest.raises(ValueError, match=r"topic '/cmd' carries std_msgs/msg/Float64MultiArray, not geometry_msgs/msg/PointStamped"):
        load_bag(mixed, command_topic="/cmd", gripper_topic="/cmd")


def test_a_folder_of_bags_is_one_batch(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    write_bag(logs / "run1", "sqlite3")
    write_bag(logs / "run2", "mcap")
    batch = load_recordings(logs)
    assert batch.y.shape == (2, N, 3) and batch.mask.all()
    np.testing.assert_array_equal(batch.u[0], batch.u[1])


def test_a_ros1_bag_loads_by_the_same_conventions(tmp_path):
    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    path = tmp_path / "run.bag"
    with Writer1(path) as w:
        conn = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        for i in range(N):
            ns = T0 + i * DT_NS
            stamp = types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            msg = types["sensor_msgs/msg/JointState"](
                header=types["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id=""),
                name=NAMES,
                position=angles(i),
                velocity=np.array([], float),
                effort=commands(i),
            )
            w.write(conn, ns, store.serialize_ros1(msg, msg.__msgtype__))
    rec = load_recording(path)
    np.testing.assert_array_equal(rec.y[7], angles(7))
    np.testing.assert_array_equal(rec.u[7], commands(7))
