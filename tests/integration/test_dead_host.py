"""A host that dies in a two-process ``jax.distributed`` sweep on 127.0.0.1 (the docs' two-host
block, run as two processes): the other process neither hangs nor aborts. Process 0 ends within
``--host-timeout`` of process 1's last heartbeat with one ``error:`` line that says which chunks
are missing and how to finish; process 1 finishes its share when process 0 dies; a resumed run
ends with the results of a sweep never interrupted, bitwise."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxfdi.cli import main

ROOT = Path(__file__).resolve().parents[2]
SWEEP = """
[sweep]
name = "hosts"
samples = 4
steps = 150
chunk_size = 2
[scenario]
fault = [[0, 1, 0], [1, 0, 1]]
[outputs]
plots = false
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def start_hosts():
    """Starts both processes of the cluster, each pausing 0.5 s after a chunk (a window for the
    kill); one CPU device in float64 each, as this process: the same program as the reference.
    Whatever still runs at the end of the test is killed (a hang fails, it does not linger)."""
    started = []

    def start(cfg, out, *extra):
        procs = hosts(cfg, out, *extra)
        started.extend(procs)
        return procs

    yield start
    for p in started:
        if p.poll() is None:
            p.kill()
            p.wait()


def hosts(cfg, out, *extra):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_ENABLE_X64="1", JAXFDI_SWEEP_PAUSE="0.5", PYTHONPATH=str(ROOT / "src"))
    env.pop("XLA_FLAGS", None)
    port = free_port()
    procs = []
    for pid in (0, 1):
        cmd = [sys.executable, "-m", "jaxfdi.cli", "sweep", str(cfg), "--out", str(out), "--cpu-devices", "1", "--no-progress"]
        cmd += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(pid), *extra]
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    return procs


def wait_for_file(path: Path, procs, timeout=120):
    t0 = time.time()
    while not path.exists():
        assert all(p.poll() is None for p in procs), [p.communicate()[0] for p in procs]
        assert time.time() - t0 < timeout
        time.sleep(0.05)


def results(out) -> dict:
    with np.load(Path(out) / "results.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("hosts")
    cfg = d / "hosts.toml"
    cfg.write_text(SWEEP)
    assert main(["sweep", str(cfg), "--out", str(d / "straight"), "--no-progress"]) == 0
    return cfg, results(d / "straight")


def assert_bitwise(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_process_1_dies_process_0_reports_it_within_the_host_timeout_and_the_resume_is_bitwise(reference, tmp_path, start_hosts):
    cfg, ref = reference
    out = tmp_path / "out"
    p0, p1 = start_hosts(cfg, out, "--host-timeout", "2")
    wait_for_file(out / "chunks" / "chunk_0000001.sha256", [p0, p1])  # process 1's first chunk
    p1.send_signal(signal.SIGKILL)
    p1.wait()
    t0 = time.time()
    text = p0.communicate(timeout=120)[0]
    # process 0 finishes its chunks 0 and 2, then notices process 1's heartbeat file is 2 s old
    # (jax.distributed's own heartbeat would abort it after 100 s; the merge wait alone: a day)
    assert p0.returncode == 2 and time.time() - t0 < 30, text
    assert "error: no sign of life for 2 s from the process(es) writing the missing chunks" in text and "(process 1: chunks 3)" in text, text
    assert f"then merge: jaxfdi sweep {cfg} --out {out} --merge-only" in text and "Traceback" not in text and "Terminating process" not in text
    assert main(["sweep", str(cfg), "--out", str(out), "--resume", "--no-progress"]) == 0  # one host finishes the sweep
    assert_bitwise(results(out), ref)


def test_process_0_dies_process_1_finishes_its_share_and_the_resume_is_bitwise(reference, tmp_path, start_hosts):
    cfg, ref = reference
    out = tmp_path / "out"
    p0, p1 = start_hosts(cfg, out)
    wait_for_file(out / "chunks" / "chunk_0000000.sha256", [p0, p1])
    p0.send_signal(signal.SIGKILL)  # the coordinator itself
    p0.wait()
    text = p1.communicate(timeout=120)[0]
    assert p1.returncode == 0 and "process 1: chunks done; process 0 merges" in text, text
    assert all((out / "chunks" / f"chunk_000000{c}.sha256").exists() for c in (1, 3))
    assert main(["sweep", str(cfg), "--out", str(out), "--num-processes", "2", "--process-id", "0", "--resume", "--no-progress"]) == 0
    assert_bitwise(results(out), ref)
