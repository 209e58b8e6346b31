"""Recordings from files: CSV and NPZ with named columns (``docs/recordings.md``), ROS 2 bags and
MCAP files through ``jaxfdi.data.bags``, one file or a folder of them as one padded batch.

Loading only reads: every check runs before a ``Recording`` is returned, and each failure is a
``ValueError`` that names the file and what is wrong.
"""

from __future__ import annotations

import csv
import io
import warnings
import zipfile
from pathlib import Path

import numpy as np

from jaxfdi.data.bags import BAG_SUFFIXES, is_bag_folder, load_bag
from jaxfdi.data.recording import Recording, from_columns, pad_recordings

TABLE_SUFFIXES = (".csv", ".npz")


def read_bytes(path: Path) -> bytes:
    """The bytes of ``path``; a missing, unreadable or empty file is a ``ValueError`` naming it."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError as exc:
        raise ValueError(f"{path}: no such file") from exc
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    if not raw.strip():
        raise ValueError(f"{path}: the file is empty")
    return raw


def csv_columns(path) -> dict:
    """``{name: (N,) float64}`` of a CSV recording: lines starting with ``#`` before the header
    are comments, then one header row of column names, then one row of numbers per sample.
    A row with another number of fields than the header (a truncated file) or an entry that
    is not a number is a ``ValueError`` naming the file, the row and the column."""
    path = Path(path)
    try:
        text = read_bytes(path).decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text (UTF-8) file") from exc
    lines = text.splitlines()
    first = next((i for i, line in enumerate(lines) if line.strip() and not line.lstrip().startswith("#")), None)
    if first is None:
        raise ValueError(f"{path}: only comments, no header row")
    header = [name.strip() for name in next(csv.reader([lines[first]]))]
    values = plain_numbers(lines[first + 1 :], len(header))
    if values is not None:
        return {name: values[:, j] for j, name in enumerate(header)}
    rows = [(first + 1 + i, r) for i, r in enumerate(csv.reader(io.StringIO("\n".join(lines[first:])))) if r]
    body = rows[1:]
    if not body:
        raise ValueError(f"{path}: a header row and no samples")
    for line, row in body:
        if len(row) != len(header):
            raise ValueError(f"{path}: line {line} has {len(row)} fields, the header {len(header)} (a truncated or damaged file?)")
    cells = np.asarray([row for _, row in body], dtype=str)
    try:
        values = np.char.strip(cells).astype(np.float64)
    except ValueError:
        for line, row in body:
            for j, cell in enumerate(row):
                try:
                    float(cell)
                except ValueError:
                    raise ValueError(f"{path}: line {line}, column {header[j]!r}: {cell!r} is not a number") from None
        raise  # pragma: no cover - numpy and float() disagree
    return {name: values[:, j] for j, name in enumerate(header)}


def plain_numbers(lines: list[str], n_fields: int) -> np.ndarray | None:
    """The rows of a CSV body of plain numbers as an ``(N, n_fields)`` float64 array, parsed in
    C by ``numpy.loadtxt`` (3-4x faster than the csv module and numpy's string conversion, to
    the same bits); None for anything else (quoted fields, a short row, a non-number, no rows):
    the careful path then reads it, or names what is wrong."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": None below
            values = np.loadtxt(io.StringIO("\n".join(lines)), delimiter=",", dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        return None
    return values if values.shape[0] and values.shape[1] == n_fields else None


def npz_columns(path) -> dict:
    """``{name: (N,) array}`` of an NPZ recording (one 1-D array per column, named as in a CSV;
    no pickles). A truncated or foreign file is a ``ValueError`` naming it."""
    path = Path(path)
    raw = read_bytes(path)
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ValueError(f"{path}: truncated or not an NPZ file ({type(exc).__name__}: {exc})") from exc


def load_recording(path, dt: float | None = None, **bag_options) -> Recording:
    """One recording from ``path``: ``.csv``, ``.npz``, or a ROS 2 bag (its folder, or an
    ``.mcap`` / ``.db3`` / ROS 1 ``.bag`` file; ``bag_options`` go to ``jaxfdi.data.load_bag``),
    on a uniform grid of step ``dt`` s (default: the recording's median sample time)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return from_columns(csv_columns(path), str(path), dt)
    if suffix == ".npz":
        return from_columns(npz_columns(path), str(path), dt)
    if suffix in BAG_SUFFIXES or is_bag_folder(path):
        return load_bag(path, dt=dt, **bag_options)
    if not path.exists():
        raise ValueError(f"{path}: no such file")
    raise ValueError(f"{path}: unknown kind of recording; give a .csv, .npz, .mcap, .db3 or .bag file or a ROS 2 bag folder")


def recording_paths(paths) -> list[Path]:
    """The recordings named by ``paths`` (files, bag folders, or folders of them, whose
    recordings are taken in name order), each once."""
    out = []
    for p in [paths] if isinstance(paths, (str, Path)) else paths:
        p = Path(p)
        if p.is_dir() and not is_bag_folder(p):
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in TABLE_SUFFIXES + BAG_SUFFIXES or is_bag_folder(q))
            if not found:
                raise ValueError(f"{p}: a folder with no recordings (.csv, .npz, .mcap, .db3, .bag, bag folders)")
            out += found
        else:
            out.append(p)
    if not out:
        raise ValueError("no recordings given")
    return list(dict.fromkeys(out))


def load_recordings(paths, dt: float | None = None, **bag_options) -> Recording:
    """Every recording of ``paths`` (files, folders of them) as one batch, padded to the longest
    with a mask (``pad_recordings``); ``dt`` and ``bag_options`` as in ``load_recording``.
    Nothing is returned unless every file loads and they fit one batch."""
    return pad_recordings([load_recording(p, dt, **bag_options) for p in recording_paths(paths)])
