"""``jaxfdi.tuning.checkpoint``: a stopped tuning run resumed from its checkpoint ends with the
parameters and history of a run never stopped (bitwise: same machine, same program); a
checkpoint of another run, a damaged one, an earlier run's file and a full disk are refused or
reported with the file and folder named, and the last good checkpoint survives them."""

import errno
import json
import os
import socket

import jax
import numpy as np
import optax
import pytest

import jaxfdi
from jaxfdi import io, tuning
from jaxfdi.io import arrays_digest, differences
from jaxfdi.tuning.checkpoint import TrainState, restore_optimiser

# 4 iterations with a re-calibration at 0 and 2 (its threshold scale is part of the state)
RUN = dict(
    iterations=4, batch_size=8, n_steps=120, calibration_runs=0, recalibrate_every=2, recalibrate_runs=14, false_alarm_rate=0.2, trainable=("k_r", "k_i")
)


def without_seconds(history):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in history]


def assert_same_run(a, b):
    """Same program, same inputs: every leaf of the parameters bitwise, the history equal."""
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert without_seconds(a.history) == without_seconds(b.history)
    assert a.scenario_steps == b.scenario_steps


@pytest.fixture(scope="module")
def straight():
    return tuning.tune(**RUN)


def stop_after(n):
    """A ``stop`` that says stop once ``n`` iterations reported progress."""
    seen = []
    return (lambda d, t, i: seen.append(d)), (lambda: len(seen) >= n)


def stopped_once(tmp_path):
    """A checkpoint ``tmp_path/run.npz`` of a run stopped after its first iteration, and its bytes."""
    ckpt = tmp_path / "run.npz"
    progress, stop = stop_after(1)
    with pytest.raises(tuning.TuneStopped):
        tuning.tune(**RUN, checkpoint=ckpt, progress=progress, stop=stop)
    return ckpt, ckpt.read_bytes()


@pytest.mark.parametrize("k", [1, 2, 3])
def test_a_stopped_run_resumes_to_the_same_parameters_bitwise(straight, tmp_path, k):
    ckpt = tmp_path / "run.npz"
    progress, stop = stop_after(k)
    with pytest.raises(tuning.TuneStopped) as info:
        tuning.tune(**RUN, checkpoint=ckpt, checkpoint_every=100, progress=progress, stop=stop)
    assert info.value.iterations_done == k and info.value.checkpoint == ckpt and str(ckpt) in str(info.value)
    saved = tuning.load_checkpoint(ckpt, tuning.run_identity(tuning.TuneConfig(**RUN), jaxfdi.default_params(), jaxfdi.Arm(), np.float32))
    assert saved.next_iteration == k and len(saved.history) == k and not saved.finished
    assert without_seconds(saved.history) == without_seconds(straight.history[:k])
    assert_same_run(tuning.tune(**RUN, checkpoint=ckpt, resume=True), straight)


def test_a_finished_loop_resumes_to_the_calibration_only(straight, tmp_path):
    ckpt = tmp_path / "run.npz"
    tuning.tune(**RUN, checkpoint=ckpt, checkpoint_every=1)  # the last checkpoint: the loop is over
    calls = []
    again = tuning.tune(**RUN, checkpoint=ckpt, resume=True, progress=lambda *a: calls.append(a))
    assert calls == [] and len(again.history) == RUN["iterations"]  # no iteration ran again
    assert_same_run(again, straight)


def test_another_run_an_earlier_file_and_a_damaged_file_are_refused(straight, tmp_path):
    ckpt, stamp = stopped_once(tmp_path)
    with pytest.raises(ValueError, match=r"run.npz exists \(an earlier run's\); resume it, or remove it"):
        tuning.tune(**RUN, checkpoint=ckpt)
    with pytest.raises(ValueError, match=r"belongs to another tuning run \(config.iterations: 4 -> 5; config.seed: 0 -> 3\)"):
        tuning.tune(**(RUN | dict(iterations=5, seed=3)), checkpoint=ckpt, resume=True)
    with pytest.raises(ValueError, match=r"another tuning run \(start.observer.k_r: \[237.4, 199.4, 161.0\] -> \[300.0, 300.0, 300.0\]\)"):
        tuning.tune(jaxfdi.default_params(k_r=300.0), **RUN, checkpoint=ckpt, resume=True)
    assert ckpt.read_bytes() == stamp  # refused runs leave it alone
    arrays = io.load_npz(ckpt, "x")
    arrays["log_k_r"] = arrays["log_k_r"] + np.float32(1e-3)  # one number changed, the checksum kept
    io.save_npz(ckpt, **arrays)
    with pytest.raises(ValueError, match=r"run.npz is damaged \(checksum mismatch\)"):
        tuning.tune(**RUN, checkpoint=ckpt, resume=True)
    ckpt.write_bytes(stamp[:200])
    with pytest.raises(ValueError, match=r"tuning checkpoint .*run.npz is damaged or not a jaxfdi result file"):
        tuning.tune(**RUN, checkpoint=ckpt, resume=True)


def test_a_second_run_on_the_same_checkpoint_is_refused_while_the_first_holds_it(straight, tmp_path):
    ckpt, stamp = stopped_once(tmp_path)
    calls = []

    def second_run(*args):  # a second resume started while the first is in its loop
        calls.append(args)
        with pytest.raises(ValueError, match=rf"another run \(process {os.getpid()} on .*\) is writing into {tmp_path}; wait for it"):
            tuning.tune(**RUN, checkpoint=ckpt, resume=True)
        assert ckpt.exists()

    assert_same_run(tuning.tune(**RUN, checkpoint=ckpt, resume=True, progress=second_run), straight)
    assert calls and not (tmp_path / ".run.npz.lock").exists()  # released at the end
    (tmp_path / ".run.npz.lock").write_text("999999999 " + socket.gethostname() + "\n")  # a killed run's lock
    ckpt.write_bytes(stamp)
    assert_same_run(tuning.tune(**RUN, checkpoint=ckpt, resume=True), straight)  # taken over


def test_a_full_disk_stops_the_run_naming_the_folder_and_it_resumes_once_space_is_back(straight, tmp_path, monkeypatch):
    ckpt = tmp_path / "run.npz"
    real = np.savez
    writes = []

    def savez(fh, **arrays):  # the second checkpoint write finds the disk full half-way
        writes.append(1)
        if len(writes) == 2:
            fh.write(b"PK\x03\x04 half a file")
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fh, **arrays)

    monkeypatch.setattr(np, "savez", savez)
    with pytest.raises(OSError, match=r"No space left on device: cannot write run.npz") as info:
        tuning.tune(**RUN, checkpoint=ckpt, checkpoint_every=1)
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]  # no temporary left
    monkeypatch.setattr(np, "savez", real)
    first = tuning.load_checkpoint(ckpt, tuning.run_identity(tuning.TuneConfig(**RUN), jaxfdi.default_params(), jaxfdi.Arm(), np.float32))
    assert first.next_iteration == 1  # the write before the full disk, intact
    assert_same_run(tuning.tune(**RUN, checkpoint=ckpt, resume=True), straight)


def test_the_file_round_trips_and_its_checksum_covers_every_array(tmp_path):
    params = {"k_r": np.array([1.0, 2.0, 3.0], np.float32)}
    opt = optax.adam(0.1)
    leaves = [np.asarray(x) + 1 for x in jax.tree_util.tree_leaves(opt.init(params))]
    history = [dict(iteration=0, objective=float("nan"), threshold=[0.1, 0.2])]
    state = TrainState(3, params, leaves, np.array([1.5, 1.0, 0.5]), 360, 2.5, history)
    identity = dict(config=dict(seed=1), start=dict(dt=0.001))
    tuning.save_checkpoint(tmp_path / "c.npz", state, identity)
    back = tuning.load_checkpoint(tmp_path / "c.npz", identity)
    assert back.next_iteration == 3 and back.scenario_steps == 360 and back.seconds == 2.5 and not back.finished
    assert np.isnan(back.history[0]["objective"]) and back.history[0]["threshold"] == [0.1, 0.2]  # NaN kept
    p, s = restore_optimiser(back, {"k_r": np.zeros(3, np.float32)}, opt.init(params))
    np.testing.assert_array_equal(p["k_r"], params["k_r"])
    for a, b in zip(jax.tree_util.tree_leaves(s), leaves, strict=True):
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    with pytest.raises(ValueError, match="does not fit this run"):
        restore_optimiser(back, {"k_r": np.zeros(2, np.float32)}, opt.init({"k_r": np.zeros(2, np.float32)}))
    base = dict(a=np.arange(3.0), b=np.asarray("x"))
    assert arrays_digest(base) != arrays_digest(dict(base, a=np.arange(3.0).astype(np.float32)))  # the dtype counts
    assert arrays_digest(base) != arrays_digest(dict(base, a=np.arange(3.0).reshape(3, 1)))  # the shape counts
    assert differences(dict(a=1, b=dict(c=[1, 2])), dict(a=1, b=dict(c=[1, 3]))) == ["b.c: [1, 2] -> [1, 3]"]
    (tmp_path / "other.npz").write_bytes((tmp_path / "c.npz").read_bytes())
    with pytest.raises(ValueError, match=r"another tuning run \(config.seed: 1 -> 2\)"):
        tuning.load_checkpoint(tmp_path / "other.npz", dict(identity, config=dict(seed=2)))
    assert json.loads(json.dumps(tuning.run_identity(tuning.TuneConfig(), jaxfdi.default_params(), jaxfdi.Arm(), np.float32)))["dtype"] == "float32"
