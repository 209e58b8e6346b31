"""Run folders of a sweep: the manifest, one atomically written file per chunk, waiting for
other processes, and reading the finished chunks back in order.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from jaxfdi import io
from jaxfdi.sweep.spec import FORMAT, SweepSpec


def chunk_path(out: Path, chunk: int) -> Path:
    return Path(out) / "chunks" / f"chunk_{chunk:07d}.npz"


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
    if resume and out.exists() and any(out.iterdir()):
        raise ValueError(f"cannot resume: {out} has no manifest.json, so it holds no sweep to resume")
    io.save_json(mpath, manifest(spec))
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
    return [c for c in range(spec.n_chunks) if not chunk_path(out, c).exists()]


def wait_for_chunks(spec, out, timeout: float, poll: float = 1.0) -> None:
    t0 = time.time()
    while True:
        missing = missing_chunks(spec, out)
        if not missing:
            return
        if time.time() - t0 > timeout:
            raise ValueError(
                f"{len(missing)} of {spec.n_chunks} chunks still missing after {timeout:g} s (first: {missing[0]}); "
                "run the other processes, then merge the folder"
            )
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
    parts = []
    for c in range(spec.n_chunks):
        with np.load(chunk_path(out, c)) as z:
            parts.append({k: z[k] for k in z.files})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
