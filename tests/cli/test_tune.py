"""``jaxfdi tune``: an optimiser run that writes a loadable params file and reduces the objective, and
bad configurations refused before anything runs, a stop on a signal and its resume."""

import errno
import json
import os
import re
import shlex
import signal
import threading

import numpy as np
import pytest
from tuning.cases import PARAMS

import jaxfdi
from jaxfdi import io, tuning
from jaxfdi.cli import main


def run_cli(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_tune_cli_writes_loadable_params_and_reduces_objective(tmp_path, capsys):
    out = tmp_path / "tuned.json"
    io.save_params(tmp_path / "start.json", PARAMS)
    code, text, err = run_cli(
        capsys,
        "tune",
        "--start",
        str(tmp_path / "start.json"),
        "--iterations",
        "8",
        "--batch-size",
        "8",
        "--steps",
        "300",
        "--learning-rate",
        "0.1",
        "--calibration-runs",
        "600",
        "--false-alarm-rate",
        "0.02",
        "--eval-scenarios",
        "8",
        "--no-progress",
        "--out",
        str(out),
    )
    assert code == 0, err
    assert "spectral radius" in text and "held-out check" in text and "calibrated on 600 fault-free runs" in text
    data = json.loads(out.read_text())
    hist = data["history"]
    assert len(hist) == 8 and hist[0]["iteration"] == 0
    # the start violates the speed bound (stability penalty ~ 1e4): the steps reach iterates
    # inside it, and the result is one of them
    assert min(r["objective"] for r in hist[4:]) < 0.2 * hist[0]["objective"]
    p = io.load_params(out)
    np.testing.assert_allclose(p.observer.k_r, data["params"]["observer"]["k_r"])
    assert np.all(np.asarray(p.observer.k_r) > 0) and np.all(np.asarray(p.detector.threshold) > 0)
    np.testing.assert_allclose(p.detector.threshold, data["calibration"]["threshold"])
    assert np.all(tuning.loop_radii(PARAMS, p.observer.k_r, p.observer.k_i) < tuning.default_radius(PARAMS))
    assert not np.allclose(p.observer.k_i, PARAMS.observer.k_i)
    assert not np.allclose(p.detector.effort_gain, PARAMS.detector.effort_gain)  # the adaptive gain is tuned too
    np.testing.assert_allclose(data["spectral_radius"], jaxfdi.spectral_radius(p.observer, p.dt), rtol=1e-6)
    code, text, err = run_cli(
        capsys, "demo", "--params", str(out), "--scenarios", "8", "--steps", "300", "--chunks", "1", "--no-plots", "--out", str(tmp_path / "demo")
    )
    assert code == 0, err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--budget", "-5"], "--budget (s) must be a finite number > 0"),
        (["--iterations", "0"], "--iterations must be a positive integer"),
        (["--false-alarm-rate", "0.7"], "--false-alarm-rate = 0.7 is outside its allowed range (0, 0.5)"),
        (["--calibration-runs", "100"], "calibration_runs must be 0 or at least 11999"),
        (["--config", "CONFIG_UNKNOWN"], "unknown keys ['itrations']"),
        (["--config", "CONFIG_BADTYPE"], "'batch_size' must be an integer"),
        (["--start", "UNSTABLE"], "unstable"),
    ],
)
def test_tune_cli_bad_configuration(tmp_path, capsys, argv, message):
    (tmp_path / "unknown.json").write_text(json.dumps({"itrations": 3}))
    (tmp_path / "badtype.json").write_text(json.dumps({"batch_size": 2.5}))
    io.save_params(tmp_path / "unstable.json", tuning.with_gains(PARAMS, 5000.0, 1e5, 0.6))
    subst = {"CONFIG_UNKNOWN": tmp_path / "unknown.json", "CONFIG_BADTYPE": tmp_path / "badtype.json", "UNSTABLE": tmp_path / "unstable.json"}
    argv = [str(subst.get(a, a)) for a in argv]
    code, _, err = run_cli(capsys, "tune", *argv, "--no-progress", "--out", str(tmp_path / "x.json"))
    assert code == 2
    assert err.startswith("error: ") and message in err
    assert not (tmp_path / "x.json").exists()


def signalling_bar(at: int, signum: int):
    """A stand-in for ``cli.progress.Bar`` that sends this process ``signum`` once iteration
    ``at`` is done: a real signal, to the command's real handler."""

    class Bar:
        def __init__(self, name, *args, **kwargs):
            self.name = name

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return None

        def __call__(self, done, total, info):
            if self.name == "tune" and done == at:
                assert threading.current_thread() is threading.main_thread()  # else no handler: the signal would end the test run
                os.kill(os.getpid(), signum)

    return Bar


def test_tune_cli_stops_on_a_signal_and_resumes_to_the_same_params(tmp_path, capsys, monkeypatch):
    from jaxfdi.cli import tune as tune_cli

    io.save_params(tmp_path / "start.json", PARAMS)
    argv = ["tune", "--start", str(tmp_path / "start.json"), "--iterations", "4", "--batch-size", "8", "--steps", "300", "--budget", "1e6"]
    argv += ["--recalibrate-every", "2", "--recalibrate-runs", "150", "--false-alarm-rate", "0.02", "--calibration-runs", "0", "--eval-scenarios", "0"]
    straight = tmp_path / "straight.json"
    assert run_cli(capsys, *argv, "--no-progress", "--out", str(straight))[0] == 0
    assert not (tmp_path / "straight.checkpoint.npz").exists()  # removed once the params file is written
    out, ckpt = tmp_path / "t.json", tmp_path / "t.checkpoint.npz"
    monkeypatch.setattr(tune_cli, "Bar", signalling_bar(2, signal.SIGTERM))
    code, text, err = run_cli(capsys, *argv, "--out", str(out))
    assert code == 143, err
    assert "SIGTERM: stopping after the current iteration" in err
    assert f"stopped by SIGTERM after 2 of 4 iterations; the state is in {ckpt}" in text
    resume = re.search(r"continue with: (.*)", text).group(1)
    assert shlex.split(resume) == ["jaxfdi", *argv, "--out", str(out), "--resume"] and ckpt.exists() and not out.exists()
    monkeypatch.undo()
    code, _, err = run_cli(capsys, *argv, "--out", str(out), "--no-progress")
    assert code == 2 and "t.checkpoint.npz holds the checkpoint of an earlier run: continue it with --resume, or remove it" in err
    code, _, err = run_cli(capsys, *argv, "--seed", "1", "--out", str(out), "--resume", "--no-progress")
    assert code == 2 and err.startswith("error: ") and "belongs to another tuning run (config.seed: 0 -> 1)" in err
    code, _, err = run_cli(capsys, *shlex.split(resume)[1:], "--no-progress")
    assert code == 0, err
    assert_same_params(straight, out)
    assert not ckpt.exists()
    # a full disk at the second checkpoint: the first is kept, and the run resumes from it
    real, writes = np.savez, []

    def savez(fh, **arrays):
        writes.append(1)
        if len(writes) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fh, **arrays)

    monkeypatch.setattr(np, "savez", savez)
    code, _, err = run_cli(capsys, *argv, "--checkpoint-every", "1", "--no-progress", "--out", str(out))
    assert code == 2 and err.startswith(
        f"error: No space left on device: cannot write t.checkpoint.npz ({tmp_path}); the last checkpoint {ckpt} is kept: free space, then jaxfdi tune "
    )
    assert err.strip().endswith("--resume") and sorted(p.name for p in tmp_path.glob("*t.checkpoint*")) == ["t.checkpoint.npz"]
    monkeypatch.undo()
    assert run_cli(capsys, *argv, "--checkpoint-every", "1", "--no-progress", "--out", str(out), "--resume")[0] == 0
    assert_same_params(straight, out)


def assert_same_params(a, b):
    a, b = json.loads(a.read_text()), json.loads(b.read_text())
    assert a["params"] == b["params"]  # bitwise: the same floats, written with 17 digits
    assert [{k: v for k, v in r.items() if k != "seconds"} for r in a["history"]] == [{k: v for k, v in r.items() if k != "seconds"} for r in b["history"]]
