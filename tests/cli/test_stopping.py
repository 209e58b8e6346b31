"""``jaxfdi.cli.stopping``: in a real process, the first SIGINT / SIGTERM asks the work to stop
(it finishes its step and exits 130 / 143), a second one ends the process at once with the same
status even while the main thread is busy; the handlers are put back afterwards; the resume
command repeats the command line."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from jaxfdi.cli.stopping import EXIT_STATUS, GracefulStop, resume_command

ROOT = Path(__file__).resolve().parents[2]

# steps of 20 ms until asked to stop; then a last step of ``sys.argv[1]`` s that signals do not
# cut short (Python resumes a sleep after running the handlers, as a compiled program's wait goes
# on). The module is loaded from its file alone: it needs only the standard library (importing
# jax would cost seconds per process).
WORKER = """
import importlib.util, sys, time
spec = importlib.util.spec_from_file_location("stopping", sys.argv[2])
stopping = importlib.util.module_from_spec(spec)
spec.loader.exec_module(stopping)
with stopping.GracefulStop("step") as stop:
    print("ready", flush=True)
    steps = 0
    while not stop():
        time.sleep(0.02)
        steps += 1
    print(f"stopped cleanly after {steps} steps", flush=True)
    time.sleep(float(sys.argv[1]))
    print("last step done", flush=True)
sys.exit(stop.exit_status)
"""


def worker(last_step: float) -> subprocess.Popen:
    module = ROOT / "src" / "jaxfdi" / "cli" / "stopping.py"
    proc = subprocess.Popen([sys.executable, "-c", WORKER, str(last_step), str(module)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "ready\n"
    return proc


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_one_signal_lets_the_work_finish_its_step_and_exit_with_its_status(signum, status):
    proc = worker(0.5)
    time.sleep(0.1)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == status == EXIT_STATUS[signum] == 128 + signum
    assert "stopped cleanly after" in out and "last step done" in out  # the step in progress was finished
    assert f"{signal.Signals(signum).name}: stopping after the current step (send it again to stop at once)" in err
    assert "Traceback" not in err


def test_a_second_signal_ends_the_process_at_once_even_in_a_long_step():
    proc = worker(60.0)
    proc.send_signal(signal.SIGTERM)
    assert "stopped cleanly" in proc.stdout.readline()  # now inside the 60 s step
    t0 = time.time()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert time.time() - t0 < 5 and proc.returncode == 130  # the second signal's status
    assert "last step done" not in out and "SIGINT again: stopping at once" in err


def test_the_handlers_are_put_back_and_nothing_is_caught_outside_the_main_thread():
    before = {s: signal.getsignal(s) for s in EXIT_STATUS}
    with GracefulStop("chunk") as stop:
        assert stop.installed and signal.getsignal(signal.SIGTERM) != before[signal.SIGTERM]
        os.kill(os.getpid(), signal.SIGTERM)  # handled here: no exit, only the flag
        for _ in range(100):
            if stop():
                break
            time.sleep(0.01)
        assert stop() and stop.exit_status == 143 and stop.name == "SIGTERM"
    assert {s: signal.getsignal(s) for s in EXIT_STATUS} == before
    seen = []

    def elsewhere():
        with GracefulStop("chunk") as other:
            seen.append((other.installed, other()))

    t = threading.Thread(target=elsewhere)
    t.start()
    t.join()
    assert seen == [(False, False)]


def test_the_resume_command_repeats_the_command_line_once_with_the_flag():
    assert resume_command(["sweep", "my sweep.toml", "--out", "o"]) == "jaxfdi sweep 'my sweep.toml' --out o --resume"
    assert resume_command(["tune", "--resume", "--out", "t.json"]) == "jaxfdi tune --out t.json --resume"
