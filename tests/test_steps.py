"""``jaxfdi.steps``: a run's finished steps read back exactly (bitwise arrays, the same floats,
NaN included), a resumed run skips them and runs the rest, and another run's folder, an earlier
run's folder without ``resume``, a damaged step, a second run into the folder and a full disk are
refused or reported with the file or folder named, leaving every finished step valid."""

import errno
import json
import os
import socket

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxfdi.steps import StepsStopped, StepStore

IDENTITY = dict(sizes=dict(runs=8, steps=400), seeds=[1, 2], name="study")


def counting(results: dict):
    """Step functions that record their calls: ``calls``, and ``step(name)`` returning ``results[name]``."""
    calls = []

    def step(name):
        def fn():
            calls.append(name)
            return results[name]

        return fn

    return calls, step


RESULT = dict(
    x=np.array([0.1, -2.5, np.float32(1e-7)], np.float32),
    value=0.1 + 0.2,  # a float that needs all 17 digits
    history=[1.5, float("nan"), float("inf")],
    n=np.int64(3),
    nested=dict(matrix=np.arange(6.0).reshape(2, 3), label="a", flag=True, none=None),
    rows=(1, 2),
)


def test_a_result_reads_back_exactly_and_a_resumed_run_skips_finished_steps(tmp_path):
    calls, step = counting(dict(a=RESULT, b=[np.zeros(2, np.float64)]))
    with StepStore(tmp_path, IDENTITY) as store:
        got = store("a", step("a"))
    np.testing.assert_array_equal(got["x"], RESULT["x"])
    assert got["x"].dtype == np.float32 and got["nested"]["matrix"].shape == (2, 3)
    assert got["value"] == 0.1 + 0.2 and got["history"][0] == 1.5 and np.isnan(got["history"][1]) and got["history"][2] == np.inf
    assert got["n"] == 3 and got["nested"]["label"] == "a" and got["nested"]["flag"] is True and got["nested"]["none"] is None
    assert got["rows"] == [1, 2]  # a tuple comes back as a list, in the run that made it too
    with StepStore(tmp_path, IDENTITY, resume=True) as store:
        again = store("a", step("a"))
        store("b", step("b"))
        assert store.done() == ["a", "b"]
    assert calls == ["a", "b"]  # "a" ran once
    assert json.dumps(again, default=lambda a: a.tolist()) == json.dumps(got, default=lambda a: a.tolist())


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=True, width=64), max_size=8), st.lists(st.floats(width=32), max_size=5))
def test_any_floats_round_trip_to_the_same_bits(tmp_path_factory, values, singles):
    folder = tmp_path_factory.mktemp("steps")
    with StepStore(folder, IDENTITY) as store:
        got = store("s", lambda: dict(values=values, array=np.asarray(singles, np.float32)))
    assert np.asarray(got["values"], np.float64).tobytes() == np.asarray(values, np.float64).tobytes()
    assert got["array"].tobytes() == np.asarray(singles, np.float32).tobytes()


def test_another_run_an_earlier_run_and_a_damaged_step_are_refused(tmp_path):
    with StepStore(tmp_path, IDENTITY) as store:
        store("a", lambda: RESULT)
    with pytest.raises(ValueError, match=r"holds 1 finished steps of this run; resume them, or remove the folder"):
        StepStore(tmp_path, IDENTITY).__enter__()
    other = dict(IDENTITY, sizes=dict(runs=16, steps=400), seeds=[1, 3])
    with pytest.raises(ValueError, match=r"belong to another run \(seeds: \[1, 2\] -> \[1, 3\]; sizes.runs: 8 -> 16\)"):
        StepStore(tmp_path, other, resume=True).__enter__()
    assert not (tmp_path / ".lock").exists()  # a refused run leaves no lock behind
    path = tmp_path / "a.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["a00000"] = arrays["a00000"] + np.float32(1e-3)  # one number changed, the checksum kept
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match=r"step result .*a.npz is damaged \(checksum mismatch\); remove it"):
        with StepStore(tmp_path, IDENTITY, resume=True) as store:
            store("a", lambda: RESULT)
    np.savez(path, a=np.zeros(1))  # a foreign file
    with pytest.raises(ValueError, match=r"step result .*a.npz is not a jaxfdi step result; remove it to run the step again"):
        with StepStore(tmp_path, IDENTITY, resume=True) as store:
            store("a", lambda: RESULT)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match=r"step result .*a.npz is damaged or not a jaxfdi result file"):
        with StepStore(tmp_path, IDENTITY, resume=True) as store:
            store("a", lambda: RESULT)
    with pytest.raises(ValueError, match=r"step name 'a/b'"):
        with StepStore(tmp_path / "new", IDENTITY) as store:
            store("a/b", lambda: 1)
    with pytest.raises(ValueError, match=r"a step result holds a set"):
        with StepStore(tmp_path / "new2", IDENTITY) as store:
            store("c", lambda: {1, 2})


def test_a_stop_comes_between_steps_and_a_second_run_into_the_folder_is_refused(tmp_path):
    said = []
    with StepStore(tmp_path, IDENTITY, stop=lambda: bool(said)) as store:
        store("a", lambda: said.append(1) or 1)  # the step during which the stop came: finished and kept
        with pytest.raises(ValueError, match=rf"another run \(process {os.getpid()} on .*\) is writing into {tmp_path}"):
            StepStore(tmp_path, IDENTITY, resume=True).__enter__()
        with pytest.raises(StepsStopped, match=r"stopped before step 'b': 1 finished steps are kept in") as info:
            store("b", lambda: 2)
    assert info.value.done == ["a"] and info.value.next_step == "b"
    (tmp_path / ".lock").write_text(f"999999999 {socket.gethostname()}\n")  # a killed run's lock: taken over
    (tmp_path / ".b.npz.abc.tmp").write_bytes(b"half")  # a killed write: removed, never read
    with StepStore(tmp_path, IDENTITY, resume=True) as store:
        assert store("a", lambda: 0) == 1 and store("b", lambda: 2) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "b.npz", "identity.json"]


def test_a_full_disk_names_the_folder_keeps_the_finished_steps_and_resumes(tmp_path, monkeypatch):
    real = np.savez

    def full(fh, **arrays):
        fh.write(b"PK\x03\x04 half a file")
        raise OSError(errno.ENOSPC, "No space left on device")

    with StepStore(tmp_path, IDENTITY) as store:
        store("a", lambda: RESULT)
        monkeypatch.setattr(np, "savez", full)
        with pytest.raises(OSError, match=r"No space left on device: cannot write b.npz") as info:
            store("b", lambda: [1.0])
    assert info.value.filename == str(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "identity.json"]  # no half file
    monkeypatch.setattr(np, "savez", real)
    with StepStore(tmp_path, IDENTITY, resume=True) as store:
        np.testing.assert_array_equal(store("a", lambda: None)["x"], RESULT["x"])
        assert store("b", lambda: [1.0]) == [1.0]


def test_a_folder_that_cannot_be_written_is_refused_before_any_step(tmp_path):
    a_file = tmp_path / "f"
    a_file.write_text("")
    ran = []
    with pytest.raises(ValueError, match=r"the steps folder .*f/sub is not writable"):  # even for root
        with StepStore(a_file / "sub", IDENTITY) as store:
            store("a", lambda: ran.append(1))
    assert ran == []
