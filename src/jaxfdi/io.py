"""Results on disk, written atomically: a file is either the old one or the complete new one."""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path

import numpy as np


def _atomic(path: Path, write, mode: str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def save_json(path, obj) -> Path:
    """Writes ``obj`` as indented JSON (numpy scalars and arrays converted)."""

    def default(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        raise TypeError(f"not JSON serialisable: {type(o)}")

    return _atomic(path, lambda fh: json.dump(obj, fh, indent=2, default=default), "w")


def save_npz(path, **arrays) -> Path:
    """Writes numpy arrays into one ``.npz``."""
    return _atomic(path, lambda fh: np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()}), "wb")


def save_text(path, text: str) -> Path:
    return _atomic(path, lambda fh: fh.write(text), "w")


def metrics_arrays(metrics, prefix: str = "") -> dict:
    """A dataclass pytree of arrays (e.g. ``Metrics``) as a flat ``{name: ndarray}``."""
    return {prefix + f.name: np.asarray(getattr(metrics, f.name)) for f in dataclasses.fields(metrics)}
