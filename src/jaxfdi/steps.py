"""Runs of several long steps that resume: the tuning experiments. Each finished step's result
is kept in a folder, written atomically with its checksum under the identity of the run it
belongs to, so a killed or stopped run continues with the steps it had not finished, and ends
with the results of a run never stopped (the finished steps are read back exactly; the others
run the same program on the same inputs). Layer 7, beside ``tuning`` (whose ``tune`` keeps its
own iteration-level checkpoint, which a step may use for a long tuning run).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from jaxfdi import io

FORMAT = "jaxfdi-steps-1"
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


class StepsStopped(Exception):
    """The run stopped before step ``next_step`` because its ``stop()`` said so; ``done`` the
    steps finished and kept in ``folder``."""

    def __init__(self, folder: Path, done: list[str], next_step: str):
        super().__init__(f"stopped before step {next_step!r}: {len(done)} finished steps are kept in {folder}")
        self.folder, self.done, self.next_step = folder, done, next_step


def pack(obj, arrays: dict):
    """``obj`` with every numpy array moved into ``arrays`` (replaced by ``{"__array__": key}``);
    floats stay Python floats, whose JSON text reads back to the same bits (a NaN as a NaN)."""
    if isinstance(obj, dict):
        if "__array__" in obj:
            raise ValueError("a step result may not hold the key '__array__'")
        return {str(k): pack(v, arrays) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [pack(v, arrays) for v in obj]
    if isinstance(obj, np.ndarray) or hasattr(obj, "__array__") and not isinstance(obj, np.generic):
        key = f"a{len(arrays):05d}"
        arrays[key] = np.asarray(obj)
        return {"__array__": key}
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise ValueError(f"a step result holds a {type(obj).__name__}: only dicts, lists, numbers, strings and arrays are kept")


def unpack(obj, arrays: dict):
    if isinstance(obj, dict):
        return arrays[obj["__array__"]] if set(obj) == {"__array__"} else {k: unpack(v, arrays) for k, v in obj.items()}
    if isinstance(obj, list):
        return [unpack(v, arrays) for v in obj]
    return obj


class StepStore:
    """The finished steps of one run in ``folder`` (``identity.json`` and ``STEP.npz`` per
    step). Use as a context manager: it holds ``folder``'s lock (``io.FolderLock``), so a second
    run into the same folder is refused while one is running.

    ``identity`` (plain JSON values): what fixes the run's results (its sizes, seeds, settings).
    A folder holding steps of another identity is refused with a ``ValueError`` naming the
    differences; a folder holding this run's steps is refused unless ``resume``, so that an
    earlier run's results are never mixed in by accident. ``stop``: called before each step
    that is not finished yet; once it says True the store raises ``StepsStopped``.
    """

    def __init__(self, folder, identity: dict, resume: bool = False, stop=None):
        self.folder = Path(folder)
        self.identity = io.jsonable(identity)
        self.resume, self.stop = resume, stop
        self.lock = None

    def __enter__(self) -> StepStore:
        io.writable_folder(self.folder, "the steps folder")
        self.lock = io.FolderLock(self.folder / ".lock")
        self.lock.__enter__()
        try:
            self.check_folder()
        except BaseException:
            self.lock.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.lock.__exit__(*exc)

    def check_folder(self) -> None:
        for leftover in self.folder.glob(".*.tmp"):  # a write cut short by a kill: never read
            leftover.unlink(missing_ok=True)
        path = self.folder / "identity.json"
        if not path.exists():
            if self.done():
                raise ValueError(f"the steps folder {self.folder} holds steps but no identity.json; remove it to start over")
            io.save_json(path, dict(format=FORMAT, identity=self.identity))
            return
        saved = io.read_json(path, "the steps identity")
        if saved.get("format") != FORMAT:
            raise ValueError(f"{path} is not a jaxfdi steps identity ({FORMAT})")
        if saved["identity"] != self.identity:
            raise ValueError(
                f"the steps in {self.folder} belong to another run ({io.shown_differences(saved['identity'], self.identity)}); remove the folder to start over"
            )
        if self.done() and not self.resume:
            raise ValueError(
                f"the steps folder {self.folder} holds {len(self.done())} finished steps of this run; resume them, or remove the folder to start over"
            )

    def path(self, name: str) -> Path:
        if not NAME.fullmatch(name):
            raise ValueError(f"step name {name!r}: letters, digits, '_', '.', '-' only")
        return self.folder / f"{name}.npz"

    def done(self) -> list[str]:
        """The names of the finished steps on disk, sorted."""
        return sorted(p.stem for p in self.folder.glob("*.npz"))

    def load(self, name: str):
        """Step ``name``'s result, verified (a damaged file is a ``ValueError`` naming it)."""
        path = self.path(name)
        arrays = io.load_checked_npz(path, "step result", "result", "remove it to run the step again")
        return unpack(json.loads(str(arrays.pop("result"))), arrays)

    def save(self, name: str, result) -> None:
        arrays: dict = {}
        text = json.dumps(pack(result, arrays))
        arrays["result"] = np.asarray(text)
        io.save_checked_npz(self.path(name), **arrays)

    def __call__(self, name: str, fn):
        """Step ``name``: its kept result when finished before, else ``fn()``'s (a dict, list,
        number or array tree), kept before it is returned."""
        path = self.path(name)
        if path.exists():
            return self.load(name)
        if self.stop is not None and self.stop():
            raise StepsStopped(self.folder, self.done(), name)
        result = fn()
        self.save(name, result)
        return self.load(name)  # what a resumed run reads: the same values either way
