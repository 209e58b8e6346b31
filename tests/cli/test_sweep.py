"""``jaxfdi sweep``: a merge that says what it waits for, bad rigid settings refused before
anything runs, and a sweep stopped by signals (its own process): finished cleanly on the first,
at once on the second, and resumed to the results of a run never stopped."""

import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxfdi import sweep as sw
from jaxfdi.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_merge_wait_says_what_it_waits_for(tmp_path, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text("[sweep]\nsamples = 4\nsteps = 100\nchunk_size = 4\n[scenario]\nfault = [[0, 1, 0], [1, 0, 1]]\n")
    code = main(
        ["sweep", str(cfg), "--out", str(tmp_path / "o"), "--num-processes", "2", "--process-id", "0", "--merge-timeout", "0.5", "--no-plots", "--no-progress"]
    )
    out, err = capsys.readouterr()
    assert code == 2 and "waiting up to 0.5 s for the other 1 process(es): 1 of 2 chunks to go" in out
    assert "still missing after 0.5 s" in err


def test_cli_refuses_bad_rigid_settings(tmp_path, capsys):
    from jaxfdi.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nname = "b"\nplant = "rigid"\n[scenario]\npayload = -1.0\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "error: scenario.payload" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    with pytest.raises(SystemExit) as exc:  # argparse: an unknown plant
        main(["tune", "--plant", "lagrange"])
    assert exc.value.code == 2 and "invalid choice: 'lagrange'" in capsys.readouterr().err


STOP_SWEEP = """
[sweep]
name = "stop"
samples = 4
steps = 150
chunk_size = 2
[scenario]
fault = [[0, 1, 0], [1, 0, 1]]
[outputs]
plots = false
"""


def start_sweep(cfg, out, *extra, pause="0"):
    """``jaxfdi sweep`` in its own process, its output in a file; ``pause`` s after each chunk (a
    window for the signal). One CPU device in float64, as this process runs: the same program."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_ENABLE_X64="1", JAXFDI_SWEEP_PAUSE=pause, PYTHONPATH=str(ROOT / "src"))
    env.pop("XLA_FLAGS", None)
    log = open(Path(out).parent / f"{Path(out).name}.log", "w+")  # noqa: SIM115 (closed by finish)
    cmd = [sys.executable, "-m", "jaxfdi.cli", "sweep", str(cfg), "--out", str(out), "--cpu-devices", "1", "--no-progress", *extra]
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, text=True), log


def finish(proc, log, timeout=120) -> str:
    proc.wait(timeout=timeout)
    log.seek(0)
    text = log.read()
    log.close()
    return text


def wait_for(predicate, proc, timeout=120):
    t0 = time.time()
    while not predicate():
        assert proc.poll() is None, "the sweep ended before the signal"
        assert time.time() - t0 < timeout
        time.sleep(0.05)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """The sweep never stopped (in this process)."""
    d = tmp_path_factory.mktemp("straight")
    cfg = d / "stop.toml"
    cfg.write_text(STOP_SWEEP)
    assert main(["sweep", str(cfg), "--out", str(d / "out"), "--no-progress"]) == 0
    return cfg, d / "out"


def results(out) -> dict:
    with np.load(Path(out) / "results.npz") as z:
        return {k: z[k] for k in z.files}


def test_sigterm_finishes_the_chunk_says_how_to_resume_and_exits_143(straight, tmp_path, capsys):
    cfg, ref = straight
    out = tmp_path / "out"
    proc, log = start_sweep(cfg, out, pause="1.0")
    wait_for(lambda: (out / "chunks" / "chunk_0000000.sha256").exists(), proc)
    proc.send_signal(signal.SIGTERM)
    text = finish(proc, log)
    assert proc.returncode == 143, text
    assert "SIGTERM: stopping after the current chunk (send it again to stop at once)" in text
    # chunk 1 was in flight when the signal came: finished and written; chunks 2 and 3 never started
    assert f"stopped by SIGTERM: 2 of 4 chunks are finished in {out}/; continue with: " in text
    assert sorted(p.name for p in (out / "chunks").iterdir()) == [f"chunk_000000{c}.{x}" for c in (0, 1) for x in ("npz", "sha256")]
    assert not (out / "results.npz").exists()
    resume = shlex.split(re.search(r"continue with: (.*)", text).group(1))
    assert resume[:2] == ["jaxfdi", "sweep"] and resume[-1] == "--resume"
    assert main([*resume[1:], "--no-progress"]) == 0
    assert "ran 2 chunks" in capsys.readouterr().out
    a, b = results(out), results(ref)
    assert sorted(a) == sorted(b)
    for k in a:  # the same program on the same chunks: bitwise
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_second_sigint_stops_at_once_and_leaves_only_whole_chunks(straight, tmp_path):
    cfg, ref = straight
    out = tmp_path / "out"
    proc, log = start_sweep(cfg, out, pause="8")
    wait_for(lambda: (out / "chunks" / "chunk_0000000.sha256").exists(), proc)
    proc.send_signal(signal.SIGINT)
    wait_for(lambda: "stopping after the current chunk" in Path(log.name).read_text(), proc)
    t0 = time.time()
    proc.send_signal(signal.SIGINT)
    text = finish(proc, log)
    assert proc.returncode == 130 and time.time() - t0 < 4, text  # not the 8 s pause: at once
    assert "SIGINT again: stopping at once" in text
    spec = sw.load_sweep(cfg)
    names = sorted(p.name for p in (out / "chunks").iterdir() if not p.name.startswith("."))
    done = sorted({int(n[6:13]) for n in names if n.endswith(".sha256")})
    assert done and not sw.store.bad_chunks(spec, out, done)  # every chunk with its checksum is whole
    for c in done:  # and holds what the uninterrupted run computed
        assert (out / "chunks" / f"chunk_{c:07d}.npz").read_bytes() == (ref / "chunks" / f"chunk_{c:07d}.npz").read_bytes()
