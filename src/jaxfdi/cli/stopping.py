"""Graceful stops of the long commands (``sweep``, ``tune``, ``compare``) on SIGINT and SIGTERM.

The first signal asks the command to stop after its current chunk, step or candidate: the
library calls the ``stop()`` it was given between them and stops there, having written what is
complete; the command then says how to resume and exits 130 (SIGINT) or 143 (SIGTERM). A second
signal ends the process at once with the same status: every file is written atomically, so
nothing on disk is half-written, and the run resumes from what was complete.
"""

from __future__ import annotations

import os
import shlex
import signal
import sys
import threading

from jaxfdi import io
from jaxfdi.steps import StepsStopped, StepStore
from jaxfdi.tuning import TuneStopped

SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + the signal's number, as a shell reports it


class GracefulStop:
    """A context manager that catches SIGINT and SIGTERM; call it for ``True`` once one came.

    Python runs signal handlers only between bytecodes of the main thread, which can sit for a
    whole chunk inside a compiled program; so the handlers only wake a watcher thread (through
    ``signal.set_wakeup_fd``, written by the interpreter's C handler the moment a signal
    arrives), which notes the first signal and ends the process on the second. ``what`` names
    the unit of work finished before stopping ("chunk", "iteration"); ``stream`` where the
    notes go (default stderr). Outside the main thread
    (where handlers cannot be set) it catches nothing and never says stop.
    """

    def __init__(self, what: str, stream=None):
        self.what = what
        self.stream = stream
        self.signum: int | None = None
        self.count = 0  # signals seen by the watcher
        self.installed = False

    def __call__(self) -> bool:
        return self.signum is not None

    @property
    def exit_status(self) -> int:
        return EXIT_STATUS.get(self.signum, 130)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else "no signal"

    def say(self, text: str) -> None:
        print(text, file=self.stream or sys.stderr, flush=True)

    def __enter__(self) -> GracefulStop:
        if threading.current_thread() is not threading.main_thread():
            return self
        self.read_fd, self.write_fd = os.pipe()
        os.set_blocking(self.write_fd, False)  # set_wakeup_fd needs a non-blocking descriptor
        self.old_handlers = {s: signal.signal(s, self.note) for s in SIGNALS}
        self.old_wakeup = signal.set_wakeup_fd(self.write_fd, warn_on_full_buffer=False)
        self.watcher = threading.Thread(target=self.watch, name="jaxfdi-stop", daemon=True)
        self.watcher.start()
        self.installed = True
        return self

    def __exit__(self, *exc) -> None:
        if not self.installed:
            return
        signal.set_wakeup_fd(self.old_wakeup)
        for s, h in self.old_handlers.items():
            signal.signal(s, signal.SIG_DFL if h is None else h)  # None: a handler set outside Python
        os.close(self.write_fd)  # the watcher reads end-of-file and ends
        self.watcher.join(timeout=5)
        os.close(self.read_fd)
        self.installed = False

    def note(self, signum, frame) -> None:
        """The Python-level handler (main thread): the flag at once for the next ``stop()``;
        the watcher counts and speaks."""
        if self.signum is None:
            self.signum = signum

    def watch(self) -> None:
        while True:
            try:
                data = os.read(self.read_fd, 64)
            except OSError:
                return
            if not data:
                return
            for signum in data:
                if signum not in EXIT_STATUS:
                    continue
                self.count += 1
                if self.count == 1:
                    self.signum = self.signum or signum
                    self.say(f"\n{self.name}: stopping after the current {self.what} (send it again to stop at once)")
                else:
                    self.say(f"\n{signal.Signals(signum).name} again: stopping at once")
                    os._exit(EXIT_STATUS[signum])  # no cleanup needed: every write is atomic


def resume_command(argv, flag: str = "--resume", program: tuple = ("jaxfdi",)) -> str:
    """The command line ``argv`` (without the program name) as a command of ``program`` that
    resumes: ``flag`` added once."""
    args = [a for a in argv if a != flag]
    return shlex.join([*program, *args, flag])


def run_steps(body, folder, identity: dict, resume: bool, argv, script: str) -> int:
    """An experiment script's resumable run: ``body(steps)`` with a ``steps.StepStore`` in
    ``folder`` under ``GracefulStop``. A first SIGINT / SIGTERM finishes the current step (a
    tuning run inside it: its current iteration, kept in its checkpoint), says how to continue
    (``python SCRIPT ARGS --resume``) and returns 130 / 143; a second one ends the process at
    once, every finished step kept. A full disk names the folder and keeps the finished steps.
    A folder the store refuses (``StepStore``) prints ``error: ...``. Returns the exit status: 0
    (the run is complete), 130 / 143 (stopped), 2 (refused), 1 (disk full)."""
    again = resume_command(argv, program=("python", script))
    with GracefulStop("step") as stop:
        store = StepStore(folder, identity, resume, stop)
        try:
            store.__enter__()
        except ValueError as exc:  # another run's folder, an earlier run's without --resume, a lock held
            print(f"error: {exc}", file=sys.stderr, flush=True)
            return 2
        try:
            body(store)
        except (StepsStopped, TuneStopped) as exc:
            print(f"\nstopped by {stop.name}: {exc}; continue with: {again}", flush=True)
            return stop.exit_status
        except OSError as exc:
            if exc.errno not in io.DISK_FULL:
                raise
            print(f"error: {exc.strerror} ({exc.filename}); the finished steps in {folder} are kept: free space, then {again}", file=sys.stderr, flush=True)
            return 1
        finally:
            store.__exit__(None, None, None)
    return 0
