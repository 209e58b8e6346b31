"""Recordings from ROS 2 bags (a bag folder, ``.db3`` or ``.mcap``) and ROS 1 ``.bag`` files,
read by ``rosbags`` (pure Python, no ROS install; the optional extra ``data``).

Conventions (``docs/recordings.md``):

- encoder readings: ``sensor_msgs/msg/JointState`` on ``joint_topic``, its ``position`` in rad,
  joints picked and ordered by ``joints`` (names; default: the first message's names, or the
  message order where it names none);
- commands: by default the ``effort`` field of those same messages; else ``command_topic``
  carrying a ``JointState`` (its ``effort``, by name) or a ``std_msgs/msg/Float64MultiArray``
  (its ``data``, in the order of ``joints``). ``command`` says what the numbers are: ``"u"``
  (V, a voltage or the controller's output) or ``"tau"`` (N m);
- gripper (optional): ``geometry_msgs/msg/PointStamped`` on ``gripper_topic``, ``point.x`` and
  ``point.y`` in m;
- time: a message's ``header.stamp`` where it has a non-zero one, else the time the bag
  logged it. Commands and the gripper are held (the latest at or before each joint state);
  joint states before the first command (or gripper message) are dropped.
"""

from __future__ import annotations

import dataclasses
import importlib
from pathlib import Path

import numpy as np

from jaxfdi.data.recording import Recording, from_columns

BAG_SUFFIXES = (".mcap", ".db3", ".bag")
JOINT_STATE = "sensor_msgs/msg/JointState"
ARRAY = "std_msgs/msg/Float64MultiArray"
POINT = "geometry_msgs/msg/PointStamped"


def is_bag_folder(path) -> bool:
    """A ROS 2 bag folder: one with a ``metadata.yaml``."""
    return Path(path).is_dir() and (Path(path) / "metadata.yaml").is_file()


def rosbags_module(name: str):
    """``rosbags.<name>``, or a ``ValueError`` saying how to install it."""
    try:
        return importlib.import_module(f"rosbags.{name}")
    except ImportError as exc:
        raise ValueError("reading ROS bags needs the rosbags package: pip install 'jaxfdi[data]'") from exc


def read_topics(path: Path, topics: list) -> dict:
    """``{topic: (msgtype, [(time ns, message), ...])}`` for the ``topics`` of the bag at
    ``path``; a missing topic, or a bag that cannot be read, is a ``ValueError`` naming it."""
    if path.is_file() and path.stat().st_size == 0:
        raise ValueError(f"{path}: the file is empty")
    if not path.exists():
        raise ValueError(f"{path}: no such file or bag folder")
    highlevel, typesys = rosbags_module("highlevel"), rosbags_module("typesys")
    store = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)
    out = {}
    try:
        with highlevel.AnyReader([path], default_typestore=store) as reader:
            present = {c.topic for c in reader.connections}
            absent = [t for t in topics if t not in present]
            if absent:
                raise LookupError(absent[0], sorted(present))
            for topic in topics:
                conns = [c for c in reader.connections if c.topic == topic]
                messages = [(stamp, reader.deserialize(raw, c.msgtype)) for c, stamp, raw in reader.messages(connections=conns)]
                out[topic] = (conns[0].msgtype, messages)
    except LookupError as missing:
        topic, present = missing.args
        raise ValueError(f"{path}: no topic {topic!r} in the bag (its topics: {', '.join(present) or 'none'})") from None
    except Exception as exc:  # rosbags raises its own error types for damaged files
        raise ValueError(f"{path}: cannot be read as a ROS bag, truncated or damaged? ({type(exc).__name__}: {exc})") from exc
    for topic, (_, messages) in out.items():
        if not messages:
            raise ValueError(f"{path}: no messages on topic {topic!r}")
    return out


def stamp_ns(message, logged: int) -> int:
    """The message's ``header.stamp`` in ns where it has a non-zero one, else ``logged``."""
    header = getattr(message, "header", None)
    if header is None:
        return int(logged)
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return ns if ns else int(logged)


def joint_values(path, topic: str, messages: list, field: str, joints: tuple) -> np.ndarray:
    """``(M, J)`` of ``field`` (``position`` or ``effort``) of ``JointState`` messages, joints
    by name (or in message order where a message names none)."""
    rows = []
    for i, (_, m) in enumerate(messages):
        values = np.asarray(getattr(m, field), np.float64)
        names = list(m.name)
        if names:
            missing = [j for j in joints if j not in names]
            if missing:
                raise ValueError(f"{path}: message {i} on {topic!r} has no joint {missing[0]!r} (it names {', '.join(names)})")
            index = [names.index(j) for j in joints]
        else:
            index = list(range(len(joints)))
        if values.shape[0] < len(names or joints) or (not names and values.shape[0] != len(joints)):
            raise ValueError(f"{path}: message {i} on {topic!r} has {values.shape[0]} {field} values for {len(names or joints)} joints")
        rows.append(values[index])
    return np.stack(rows)


def held_on(times: np.ndarray, source_times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values (M, C)`` logged at ``source_times`` held onto ``times``: the latest at or before."""
    order = np.argsort(source_times, kind="stable")
    idx = np.searchsorted(source_times[order], times, side="right") - 1
    return values[order][np.maximum(idx, 0)]


def command_rows(path, topic: str, msgtype: str, messages: list, joints: tuple) -> np.ndarray:
    """``(M, J)`` commands of a ``JointState`` (``effort``) or ``Float64MultiArray`` (``data``) topic."""
    if msgtype == JOINT_STATE:
        empty = [i for i, (_, m) in enumerate(messages) if len(m.effort) == 0]
        if empty:
            raise ValueError(f"{path}: message {empty[0]} on {topic!r} has no effort values; name the topic that carries the commands")
        return joint_values(path, topic, messages, "effort", joints)
    if msgtype == ARRAY:
        rows = [np.asarray(m.data, np.float64) for _, m in messages]
        bad = [i for i, r in enumerate(rows) if r.shape != (len(joints),)]
        if bad:
            raise ValueError(f"{path}: message {bad[0]} on {topic!r} has {rows[bad[0]].shape[0]} values for {len(joints)} joints")
        return np.stack(rows)
    raise ValueError(f"{path}: commands on {topic!r} are {msgtype}; expected {JOINT_STATE} (effort) or {ARRAY}")


def load_bag(
    path, *, joint_topic: str = "/joint_states", command_topic: str | None = None, command: str = "u", gripper_topic: str | None = None, joints=None, dt=None
) -> Recording:
    """One ``Recording`` from a ROS 2 bag or MCAP file (conventions in the module docstring),
    on a uniform grid of step ``dt`` s (default: the median sample time of the joint states).

    Args:
      path: a bag folder, or an ``.mcap``, ``.db3`` or ROS 1 ``.bag`` file.
      joint_topic: the ``JointState`` topic of the encoder readings.
      command_topic: the commands' topic (None: the efforts of ``joint_topic``).
      command: ``"u"`` (commands in V) or ``"tau"`` (joint torques in N m).
      gripper_topic: a ``PointStamped`` topic of the gripper position, or None.
      joints: joint names in the order of the recording's columns (default: the first message's).
    """
    path = Path(path)
    if command not in ("u", "tau"):
        raise ValueError(f"command must be 'u' (V) or 'tau' (N m), got {command!r}")
    own = command_topic in (None, joint_topic)
    topics = list(dict.fromkeys(t for t in (joint_topic, None if own else command_topic, gripper_topic) if t))
    data = read_topics(path, topics)
    msgtype, states = data[joint_topic]
    if msgtype != JOINT_STATE:
        raise ValueError(f"{path}: topic {joint_topic!r} carries {msgtype}, not {JOINT_STATE}")
    first = states[0][1]
    order = tuple(joints) if joints else tuple(first.name) or tuple(f"#{j + 1}" for j in range(len(first.position)))
    times = np.asarray([stamp_ns(m, logged) for logged, m in states], np.int64)
    y = joint_values(path, joint_topic, states, "position", order)
    ctype, cmsgs = (msgtype, states) if own else data[command_topic]
    cmd = command_rows(path, joint_topic if own else command_topic, ctype, cmsgs, order)
    ctimes = times if own else np.asarray([stamp_ns(m, logged) for logged, m in cmsgs], np.int64)
    keep = times >= ctimes.min()
    grip = None
    if gripper_topic:
        gtype, gmsgs = data[gripper_topic]
        if gtype != POINT:
            raise ValueError(f"{path}: topic {gripper_topic!r} carries {gtype}, not {POINT}")
        gtimes = np.asarray([stamp_ns(m, logged) for logged, m in gmsgs], np.int64)
        grip = held_on(times, gtimes, np.asarray([[m.point.x, m.point.y] for _, m in gmsgs], np.float64))
        keep &= times >= gtimes.min()
    if not np.any(keep):
        raise ValueError(f"{path}: no joint state on {joint_topic!r} at or after the first command (or gripper message)")
    t0 = int(times[keep][0])
    columns = {"t": (times[keep] - t0) * 1e-9}
    columns |= {f"y{j + 1}": y[keep, j] for j in range(len(order))}
    held = held_on(times, ctimes, cmd)[keep]
    columns |= {f"{command}{j + 1}": held[:, j] for j in range(len(order))}
    if grip is not None:
        columns |= {"xg": grip[keep, 0], "yg": grip[keep, 1]}
    rec = from_columns(columns, str(path), dt)
    return dataclasses.replace(rec, start=np.asarray(t0 * 1e-9 + float(rec.start)))
