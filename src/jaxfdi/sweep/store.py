"""Run folders of a sweep: the manifest, one atomically written file per chunk, waiting for
other processes, and reading the finished chunks back in order.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

import numpy as np

from jaxfdi import io
from jaxfdi.batching import Progress
from jaxfdi.sweep.chunks import chunk_rows
from jaxfdi.sweep.schema import FORMAT
from jaxfdi.sweep.spec import SweepSpec


def chunk_path(out: Path, chunk: int) -> Path:
    return Path(out) / "chunks" / f"chunk_{chunk:07d}.npz"


def checksum_path(out: Path, chunk: int) -> Path:
    """The chunk's sha256, written after the chunk file: a chunk without it is unfinished."""
    return Path(out) / "chunks" / f"chunk_{chunk:07d}.sha256"


def lock_path(out: Path, process_id: int) -> Path:
    return Path(out) / f".lock-process-{process_id}"


def write_chunk(spec: SweepSpec, out, chunk: int, cols: dict) -> None:
    """The chunk's columns, its index and the config hash (so a file copied from another
    chunk or sweep is recognised), then its checksum."""
    path = io.save_npz(chunk_path(out, chunk), **cols, meta_chunk=np.int64(chunk), meta_config_hash=np.asarray(spec.config_hash))
    io.save_text(checksum_path(out, chunk), io.sha256(path) + "\n")


def read_chunk(spec: SweepSpec, out, chunk: int) -> tuple[dict | None, str | None]:
    """Chunk ``chunk`` of ``out``, verified: ``(columns, None)``, or ``(None, why it cannot be
    used)``: missing, unfinished, damaged, another chunk's or another sweep's."""
    path, digest = chunk_path(out, chunk), checksum_path(out, chunk)
    if not path.exists():
        return None, "missing"
    if not digest.exists():
        return None, "unfinished (no checksum)"
    try:
        if digest.read_text().strip() != io.sha256(path):
            return None, "checksum mismatch (damaged or replaced)"
        cols = io.load_npz(path, "chunk file")
    except (OSError, ValueError) as exc:
        return None, f"unreadable ({exc})"
    if "meta_chunk" not in cols or int(cols["meta_chunk"]) != chunk:
        return None, f"holds chunk {int(cols['meta_chunk']) if 'meta_chunk' in cols else '?'}, not {chunk}"
    if str(cols.get("meta_config_hash")) != spec.config_hash:
        return None, "belongs to another sweep (config hash differs)"
    _, first, stop = chunk_rows(spec, chunk)
    if len(cols.get("index", ())) != stop - first:
        return None, f"has {len(cols.get('index', ()))} rows, not {stop - first}"
    return cols, None


def remove_temporaries(out, chunks) -> list[Path]:
    """Removes the temporary files that a run killed while writing ``chunks`` left behind
    (``.chunk_N.npz.*.tmp``: never read, the atomic rename did not happen). Only a process's
    own chunks: another process may be writing its own. Returns the removed paths."""
    folder = Path(out) / "chunks"
    found = []
    for c in chunks:
        for name in (chunk_path(out, c).name, checksum_path(out, c).name):
            found += folder.glob(f".{name}.*.tmp")
    for p in found:
        p.unlink(missing_ok=True)
    return found


def bad_chunks(spec: SweepSpec, out, chunks) -> dict:
    """``{chunk: problem}`` for the chunks of ``chunks`` that are not complete and valid."""
    found = {c: read_chunk(spec, out, c)[1] for c in chunks}
    return {c: why for c, why in found.items() if why is not None}


def discard_chunk(out, chunk: int) -> None:
    for path in (checksum_path(out, chunk), chunk_path(out, chunk)):
        path.unlink(missing_ok=True)


def manifest(spec: SweepSpec) -> dict:
    return dict(
        format=FORMAT,
        name=spec.name,
        kind=spec.kind,
        config_hash=spec.config_hash,
        config=spec.config,
        n_scenarios=spec.n_scenarios,
        n_cells=spec.n_cells,
        samples=spec.samples,
        steps=spec.steps,
        chunk_size=spec.chunk_size,
        n_chunks=spec.n_chunks,
        dtype=spec.dtype,
    )


def prepare_out(spec: SweepSpec, out, resume: bool) -> Path:
    """Creates ``out`` with its manifest, or checks the manifest of a sweep being resumed.

    A folder holding another sweep (different config hash) is always refused; a folder
    holding this sweep is refused without ``resume`` (nothing is overwritten silently).
    """
    out = Path(out)
    mpath = out / "manifest.json"
    if mpath.exists():
        old = io.read_json(mpath, "sweep manifest")  # unreadable: remove the folder or pick another
        if old.get("config_hash") != spec.config_hash:
            raise ValueError(
                f"the output folder {out} holds a different sweep ('{old.get('name')}', config hash {str(old.get('config_hash'))[:12]}...; "
                f"this one is {spec.config_hash[:12]}...); pick another output folder or remove it"
            )
        if not resume:
            raise ValueError(f"the output folder {out} already holds this sweep; resume it to continue (finished chunks are kept)")
        return out
    if resume and out.exists() and any(p for p in out.iterdir() if not p.name.startswith((".lock-process-", ".alive-process-"))):
        raise ValueError(f"cannot resume: {out} has no manifest.json, so it holds no sweep to resume")
    try:
        io.save_json(mpath, manifest(spec), exclusive=True)
    except FileExistsError:  # another run created it between the check and now
        return prepare_out(spec, out, resume)
    return out


def wait_for_manifest(spec, out, timeout=600.0):
    out = Path(out)
    t0 = time.time()
    while not (out / "manifest.json").exists():
        if time.time() - t0 > timeout:
            raise ValueError(f"process 0 wrote no {out}/manifest.json within {timeout:g} s")
        time.sleep(0.2)
    old = io.read_json(out / "manifest.json", "sweep manifest")
    if old.get("config_hash") != spec.config_hash:
        raise ValueError(f"the output folder {out} holds a different sweep (config hash {str(old.get('config_hash'))[:12]}...)")
    return out


def missing_chunks(spec: SweepSpec, out) -> list[int]:
    """Chunks without a finished file (their checksum is written last)."""
    return [c for c in range(spec.n_chunks) if not checksum_path(out, c).exists()]


def alive_path(out: Path, process_id: int) -> Path:
    """A process's sign of life in a run with several processes: touched while it runs."""
    return Path(out) / f".alive-process-{process_id}"


class Heartbeat:
    """Touches ``alive_path(out, process_id)`` every ``interval`` s from a thread while the
    context is open, so process 0 can tell a slow process (compiling, a long chunk) from a dead
    one. Use as a context manager; the file stays (its age says since when the process is gone)."""

    def __init__(self, out, process_id: int, interval: float):
        self.path = alive_path(out, process_id)
        self.interval = interval
        self.done = threading.Event()

    def __enter__(self) -> Heartbeat:
        io.save_text(self.path, f"{os.getpid()} {socket.gethostname()}\n")
        self.thread = threading.Thread(target=self.beat, name="jaxfdi-heartbeat", daemon=True)
        self.thread.start()
        return self

    def beat(self) -> None:
        while not self.done.wait(self.interval):
            try:
                os.utime(self.path)
            except OSError:  # a full or flaky disk: the next beat tries again
                pass

    def __exit__(self, *exc) -> None:
        self.done.set()
        self.thread.join()


class ProcessesSilent(ValueError):
    """Processes that own missing chunks gave no sign of life (``Heartbeat``) for ``timeout`` s:
    ``owners`` ``{process: [missing chunk, ...]}``."""

    def __init__(self, out, timeout: float, owners: dict):
        listed = "; ".join(f"process {p}: chunks {', '.join(map(str, cs[:5]))}{' ...' if len(cs) > 5 else ''}" for p, cs in owners.items())
        super().__init__(f"no sign of life for {timeout:g} s from the process(es) writing the missing chunks of {out} ({listed}): they have died or hang")
        self.owners = owners


def silent_owners(out, missing: list[int], num_processes: int, timeout: float, waited: float) -> dict:
    """``{process: chunks}`` of the owners of ``missing`` whose heartbeat is older than
    ``timeout`` s (or absent after ``waited`` > ``timeout`` s)."""
    owners = {}
    for c in missing:
        owners.setdefault(c % num_processes, []).append(c)
    now = time.time()
    silent = {}
    for p, chunks in sorted(owners.items()):
        try:
            age = now - alive_path(out, p).stat().st_mtime
        except FileNotFoundError:
            age = waited
        if age > timeout:
            silent[p] = chunks
    return silent


def wait_for_chunks(
    spec, out, timeout: float, poll: float = 1.0, progress: Progress | None = None, stop=None, host_timeout: float | None = None, num_processes: int = 1
) -> bool:
    """Waits until every chunk is finished (``progress(done, total, {})`` on each poll);
    True then, False as soon as ``stop()`` is True. ``ValueError`` after ``timeout`` s in all;
    with ``host_timeout``, ``ProcessesSilent`` once a process that owns missing chunks (chunk
    ``i`` is process ``i % num_processes``'s) gave no sign of life (``Heartbeat``) for that long."""
    t0 = time.time()
    while True:
        missing = missing_chunks(spec, out)
        if progress is not None:
            progress(spec.n_chunks - len(missing), spec.n_chunks, {})
        if not missing:
            return True
        if stop is not None and stop():
            return False
        if time.time() - t0 > timeout:
            raise ValueError(
                f"{len(missing)} of {spec.n_chunks} chunks still missing after {timeout:g} s (first: {missing[0]}); "
                "run the other processes, then merge the folder"
            )
        silent = silent_owners(out, missing, num_processes, host_timeout, time.time() - t0) if host_timeout is not None else {}
        if silent:
            raise ProcessesSilent(out, host_timeout, silent)
        time.sleep(poll)


def load_results(spec: SweepSpec, out) -> dict:
    """Concatenates every chunk file (in chunk order = scenario order): per-scenario columns."""
    mpath = Path(out) / "manifest.json"
    if not mpath.exists():
        raise ValueError(f"{out} holds no sweep (no manifest.json)")
    if io.read_json(mpath, "sweep manifest").get("config_hash") != spec.config_hash:
        raise ValueError(f"{out} holds a different sweep than this config (config hash differs); pick the matching output folder")
    missing = missing_chunks(spec, out)
    if missing:
        raise ValueError(f"{len(missing)} of {spec.n_chunks} chunks are missing in {out}/chunks (first: {missing[0]}); resume the sweep to finish them")
    read = [read_chunk(spec, out, c) for c in range(spec.n_chunks)]  # each file read once
    bad = {c: why for c, (_, why) in enumerate(read) if why is not None}
    if bad:
        listed = "; ".join(f"chunk {c}: {why}" for c, why in list(bad.items())[:5])
        raise ValueError(f"{len(bad)} chunk file(s) in {out}/chunks cannot be used ({listed}); resume the sweep to recompute them")
    parts = [cols for cols, _ in read]
    keys = [k for k in parts[0] if not k.startswith("meta_")]
    return {k: np.concatenate([p[k] for p in parts]) for k in keys}
