"""Files: atomic writes (JSON, npz, CSV, text), reading with clear errors, and the params
file format of ``SimParams``."""

from __future__ import annotations

import csv
import dataclasses
import errno
import hashlib
import json
import os
import socket
import tempfile
import zipfile
from pathlib import Path

import jax
import numpy as np

from jaxfdi._validation import numeric_array
from jaxfdi.core.control import PIGains
from jaxfdi.core.detection import DetectorSettings
from jaxfdi.core.diagnosis import DiagnosisSettings
from jaxfdi.core.observer import ObserverGains
from jaxfdi.core.plant import JointModel
from jaxfdi.dynamics import RigidArm
from jaxfdi.residuals import ObserverSettings, generator_class, generator_name
from jaxfdi.sim.params import SimParams, check_outputs, check_params


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _atomic(path: Path, write, mode: str, exclusive: bool = False) -> Path:
    """Writes through a temporary file in the same folder, then renames it into place: a
    reader sees the old file or the complete new one. Permissions follow the umask (as
    ``open`` would). ``exclusive``: fail with ``FileExistsError`` if ``path`` exists (no race)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        if exclusive:
            os.link(tmp, path)  # atomic create-if-absent
            os.unlink(tmp)
        else:
            os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.errno in DISK_FULL:  # the write itself names no file: name the folder
            raise OSError(exc.errno, f"{exc.strerror}: cannot write {path.name}", str(path.parent)) from exc
        raise
    return path


# errno values of a full disk or quota: the folder is named, the finished files stay valid
DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def probe_writable(path: Path) -> None:
    """Creates and removes a temporary file in folder ``path`` (``OSError`` when it cannot)."""
    fd, probe = tempfile.mkstemp(prefix=".write_test.", dir=path)
    os.close(fd)
    os.unlink(probe)


def writable_folder(path, what: str) -> Path:
    """Creates folder ``path`` if needed and checks a file can be written in it, before any
    work starts (``ValueError`` naming ``what`` and the reason)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {path} is a file, not a folder; pick a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe_writable(path)
    except OSError as exc:
        raise ValueError(f"{what} {path} is not writable: {exc.strerror or exc}; pick another folder") from exc
    return path


def sha256(path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def arrays_digest(arrays: dict) -> str:
    """sha256 over the names, dtypes, shapes and bytes of ``arrays`` in name order (the checksum
    a checkpoint or step file carries inside itself)."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def differences(old, new, where: str = "") -> list[str]:
    """The leaves where two JSON trees (a run's identity) differ, as ``name: old -> new``."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for k in sorted(set(old) | set(new)) for d in differences(old.get(k), new.get(k), f"{where}.{k}" if where else k)]
    return [] if old == new else [f"{where}: {json.dumps(old)} -> {json.dumps(new)}"]


def shown_differences(old, new, limit: int = 6) -> str:
    """``differences(old, new)`` joined for a message, the first ``limit`` of them."""
    diff = differences(old, new)
    return "; ".join(diff[:limit]) + (f"; and {len(diff) - limit} more" if len(diff) > limit else "")


def save_checked_npz(path, **arrays) -> Path:
    """``save_npz`` with the arrays' ``arrays_digest`` inside the file (``checksum``)."""
    return save_npz(path, **arrays, checksum=np.asarray(arrays_digest(arrays)))


def load_checked_npz(path, what: str, needs: str, remedy: str) -> dict:
    """The arrays of a ``save_checked_npz`` file, verified: a damaged file, or one without
    ``checksum`` and ``needs`` (a foreign file), is a ``ValueError`` naming ``what`` and
    ``path`` and ending in ``remedy``."""
    arrays = load_npz(path, what)
    if "checksum" not in arrays or needs not in arrays:
        raise ValueError(f"{what} {path} is not a jaxfdi {what}; {remedy}")
    if str(arrays.pop("checksum")) != arrays_digest(arrays):
        raise ValueError(f"{what} {path} is damaged (checksum mismatch); {remedy}")
    return arrays


def load_npz(path, what: str) -> dict:
    """The arrays of an ``.npz`` written by ``save_npz`` (no pickles); a truncated or foreign
    file is a ``ValueError`` naming it."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ValueError(f"{what} {path} is damaged or not a jaxfdi result file ({type(exc).__name__}: {exc})") from exc


class FolderLock:
    """An exclusive lock file (``O_CREAT | O_EXCL``) holding ``pid host``: a second run into
    the same folder is refused; a lock whose process is gone on this host is stale and taken
    over. Use as a context manager; the lock file is removed on exit."""

    def __init__(self, path):
        self.path = Path(path)

    def __enter__(self) -> FolderLock:
        me = f"{os.getpid()} {socket.gethostname()}"
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
            except FileExistsError:
                if not self._stale():
                    owner = self._owner()
                    raise ValueError(
                        f"another run (process {owner[0]} on {owner[1]}) is writing into {self.path.parent}; "
                        f"wait for it to finish, or remove {self.path} if that run is dead"
                    ) from None
                self.path.unlink(missing_ok=True)  # a killed run's lock: take it over
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(me + "\n")
            return self
        raise ValueError(f"could not take the lock {self.path}; remove it if no run is using the folder")

    def __exit__(self, *exc) -> None:
        self.path.unlink(missing_ok=True)

    def _owner(self) -> tuple[str, str]:
        try:
            pid, host = (self.path.read_text().split() + ["?", "?"])[:2]
        except OSError:
            return "?", "?"
        return pid, host

    def _stale(self) -> bool:
        pid, host = self._owner()
        if host != socket.gethostname() or not pid.isdigit():
            return False  # another host's run, or a lock being written: cannot tell, keep it
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False


def read_text(path, what: str) -> str:
    """The text of ``path``; a missing or unreadable file is a ``ValueError`` naming ``what``."""
    path = Path(path)
    try:
        return path.read_text()
    except FileNotFoundError as exc:
        raise ValueError(f"{what} {path} does not exist") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} {path} cannot be read: {exc}") from exc


def read_json(path, what: str):
    """The parsed JSON of ``path`` (``ValueError`` naming ``what`` when missing or invalid)."""
    try:
        return json.loads(read_text(path, what))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what} {path} is not valid JSON: {exc}") from exc


def jsonable(obj):
    """``obj`` (dicts, lists, numbers, numpy scalars and arrays) as plain JSON values, every
    non-finite float (``nan``, ``inf``) as None: strict JSON has no NaN."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def save_json(path, obj, exclusive: bool = False) -> Path:
    """Writes ``obj`` as indented strict JSON (numpy converted, ``nan``/``inf`` as null);
    ``exclusive``: only if ``path`` does not exist yet (``FileExistsError`` otherwise)."""
    return _atomic(path, lambda fh: json.dump(jsonable(obj), fh, indent=2, allow_nan=False), "w", exclusive)


def save_npz(path, **arrays) -> Path:
    """Writes numpy arrays into one ``.npz``."""
    return _atomic(path, lambda fh: np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()}), "wb")


def save_text(path, text: str) -> Path:
    return _atomic(path, lambda fh: fh.write(text), "w")


def metrics_arrays(metrics, prefix: str = "") -> dict:
    """A dataclass pytree of arrays (e.g. ``Metrics``) as a flat ``{name: ndarray}``."""
    return {prefix + f.name: np.asarray(getattr(metrics, f.name)) for f in dataclasses.fields(metrics)}


def params_to_dict(params) -> dict:
    """``SimParams`` as nested plain lists (JSON-ready); the residual generator as a table with
    its ``name`` and settings."""

    def conv(node):
        if dataclasses.is_dataclass(node):
            return {f.name: conv(getattr(node, f.name)) for f in dataclasses.fields(node)}
        return np.asarray(jax.device_get(node)).tolist()

    out = conv(params)
    if isinstance(params, SimParams):
        out["generator"] = {"name": generator_name(params.generator)} | out["generator"]
    return out


PARAMS_FORMAT = "jaxfdi-params-2"


def _upgrade_format_1(detector: dict) -> dict:
    """Format 1 had a set-point excitation tolerance and no adaptive threshold: a fixed threshold."""
    d = {k: v for k, v in detector.items() if k != "excite_tol"}
    return {"effort_gain": [0.0] * len(np.atleast_1d(d.get("threshold", 0.0))), "effort_pole": 0.98, **d}


def save_params(path, params, **extra) -> Path:
    """Writes ``SimParams`` (and any JSON-ready ``extra`` entries, e.g. a tuning history)
    to a JSON file that ``load_params`` reads back."""
    return save_json(path, dict(format=PARAMS_FORMAT, params=params_to_dict(params), **extra))


def load_params(path):
    """Reads ``SimParams`` written by ``save_params``; a missing or unknown field is an error."""
    path = Path(path)
    return params_from_dict(read_json(path, "params file"), path)


def params_from_dict(data, path="params") -> SimParams:
    """``SimParams`` from the content of a params file (``dict(format=..., params=...)``, as
    ``save_params`` writes it); ``path`` names it in the errors."""
    if not isinstance(data, dict) or data.get("format") not in (PARAMS_FORMAT, "jaxfdi-params-1"):
        raise ValueError(f"{path} is not a jaxfdi params file (format '{PARAMS_FORMAT}')")
    if not isinstance(data.get("params"), dict):
        raise ValueError(f"params file {path} has no 'params' table")
    if data["format"] == "jaxfdi-params-1" and isinstance(data["params"].get("detector"), dict):
        data["params"]["detector"] = _upgrade_format_1(data["params"]["detector"])

    def build(cls, d, where):
        if not isinstance(d, dict):
            raise ValueError(f"params file {path}: '{where}' must be a table")
        names = {f.name for f in dataclasses.fields(cls)}
        if set(d) != names:
            raise ValueError(f"params file {path}: '{where}' needs fields {sorted(names)}, got {sorted(d)}")
        return d

    # files written before the diagnosis settings or the generators existed: the defaults
    # (encoders only, the paper's observer)
    p = build(SimParams, {"diagnosis": params_to_dict(DiagnosisSettings()), "generator": {"name": ObserverSettings.name}} | data["params"], "params")
    c = build(PIGains, p["controller"], "controller")
    o = build(ObserverGains, p["observer"], "observer")
    rigid = isinstance(o["model"], dict) and "lengths" in o["model"]  # the nominal coupled arm
    m = build(RigidArm, o["model"], "observer.model") if rigid else build(JointModel, o["model"], "observer.model")
    d = build(DetectorSettings, p["detector"], "detector")
    try:
        num = lambda v, where: np.asarray(numeric_array(where, v), np.float64)  # noqa: E731 (NaN stays NaN: refused below)
        if isinstance(d["hold"], bool) or not isinstance(d["hold"], int):
            raise ValueError(f"detector.hold must be an integer >= 1, got {d['hold']!r}")
        params = SimParams(
            dt=num(p["dt"], "dt"),
            controller=PIGains(**{k: num(v, f"controller.{k}") for k, v in c.items()}),
            observer=ObserverGains(k_r=num(o["k_r"], "observer.k_r"), k_i=num(o["k_i"], "observer.k_i"), model=model_from(m, rigid, num)),
            detector=DetectorSettings(**{k: np.int32(v) if k == "hold" else num(v, f"detector.{k}") for k, v in d.items()}),
            diagnosis=diagnosis_from(build(DiagnosisSettings, p["diagnosis"], "diagnosis"), num, len(np.atleast_1d(o["k_r"]))),
            generator=generator_from(p["generator"], num, build),
        )
        check_params(params)
    except ValueError as exc:
        raise ValueError(f"params file {path}: {exc}") from exc
    return params


def generator_from(g, num, build):
    """The residual generator from its params-file entry: a table with its registry ``name``
    and settings (``null``, as files written before the registry hold it: the paper's observer)."""
    if g is None:
        return ObserverSettings()
    if not isinstance(g, dict) or "name" not in g:
        raise ValueError(f"generator must be a table with a 'name' (or null: the paper's observer), got {g!r}")
    cls = generator_class(g["name"])
    fields = build(cls, {k: v for k, v in g.items() if k != "name"}, "generator")
    return cls(**{k: num(v, f"generator.{k}") for k, v in fields.items()})


def diagnosis_from(d: dict, num, n_joints: int) -> DiagnosisSettings:
    """The diagnosis settings from their params-file table."""
    for k in ("window", "wait"):
        if isinstance(d[k], bool) or not isinstance(d[k], int):
            raise ValueError(f"diagnosis.{k} must be an integer (samples), got {d[k]!r}")
    outputs = d["outputs"]
    if outputs is not None and not (isinstance(outputs, list) and all(isinstance(o, str) for o in outputs)):
        raise ValueError(f"diagnosis.outputs must be null or a list of output names, got {outputs!r}")
    return DiagnosisSettings(
        gripper_threshold=num(d["gripper_threshold"], "diagnosis.gripper_threshold"),
        window=np.int32(d["window"]),
        wait=np.int32(d["wait"]),
        fit_margin=num(d["fit_margin"], "diagnosis.fit_margin"),
        outputs=check_outputs("diagnosis.outputs", outputs, n_joints),
    )


def model_from(m: dict, rigid: bool, num):
    """The observer's nominal model from its params-file table."""
    if not rigid:
        return JointModel(a=num(m["a"], "model.a"), b=num(m["b"], "model.b"))
    steps = m["substeps"]
    if isinstance(steps, bool) or not isinstance(steps, int):
        raise ValueError(f"observer.model.substeps must be an integer >= 1, got {steps!r}")
    return RigidArm(**{k: num(v, f"model.{k}") for k, v in m.items() if k != "substeps"}, substeps=steps)


def _csv_strings(col: np.ndarray) -> list:
    col = np.asarray(col)
    if col.dtype == np.bool_:
        return np.where(col, "1", "0").tolist()
    if np.issubdtype(col.dtype, np.integer):
        return col.astype(str).tolist()
    if np.issubdtype(col.dtype, np.floating):
        # repr-exact for float64 needs 17 digits; float32 round-trips with 9
        fmt = "%.9g" if col.dtype == np.float32 else "%.17g"
        return np.char.mod(fmt, col).tolist()
    return [str(v).replace(",", ";") for v in col.tolist()]


def save_csv(path, columns: dict) -> Path:
    """Writes equal-length 1-D columns ``{name: (N,) array}`` as a CSV with a header row.

    Booleans are written 0/1, floats so that they read back exactly (9 significant digits
    for float32, 17 for float64; ``inf``/``nan`` as such), strings with commas replaced by
    ``;``.
    """
    names = list(columns)
    lengths = {len(np.asarray(columns[k])) for k in names}
    if len(lengths) > 1:
        raise ValueError(f"save_csv: columns have different lengths {sorted(lengths)}")
    cols = [_csv_strings(columns[k]) for k in names]

    def write(fh):
        fh.write(",".join(names) + "\n")
        for start in range(0, lengths.pop() if lengths else 0, 65536):
            block = [c[start : start + 65536] for c in cols]
            fh.write("".join(",".join(row) + "\n" for row in zip(*block)))

    return _atomic(path, write, "w")


def load_csv(path) -> dict:
    """Reads a CSV written by :func:`save_csv` back as ``{name: ndarray}`` (numbers as float64
    where every entry parses, else strings)."""

    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{path} is empty")
    out = {}
    for i, name in enumerate(rows[0]):
        vals = [r[i] for r in rows[1:]]
        try:
            out[name] = np.asarray(vals, np.float64)
        except ValueError:
            out[name] = np.asarray(vals)
    return out
