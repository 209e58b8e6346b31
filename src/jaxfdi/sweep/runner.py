"""Runs this process's share of a sweep's chunks, overlapping host work with the devices."""

from __future__ import annotations

import time

from jaxfdi import io
from jaxfdi.batching import Progress
from jaxfdi.sim.devices import process_share
from jaxfdi.sweep.chunks import chunk_rows, chunk_scenarios, finish_chunk, start_chunk
from jaxfdi.sweep.spec import SweepSpec
from jaxfdi.sweep.store import bad_chunks, checksum_path, chunk_path, discard_chunk, lock_path, prepare_out, remove_temporaries, wait_for_manifest, write_chunk


def my_chunks(n_chunks: int, process_id: int, num_processes: int) -> list[int]:
    """Chunk ``i`` goes to process ``i % num_processes``."""

    return process_share(n_chunks, process_id, num_processes)


def run_sweep(
    spec: SweepSpec,
    out,
    *,
    resume: bool = False,
    process_id: int = 0,
    num_processes: int = 1,
    progress: Progress | None = None,
    pause: float = 0.0,
    stop=None,
) -> dict:
    """Runs this process's share of the chunks, writing each finished chunk atomically.

    Chunks already on disk are skipped (``resume``). Host work (generating the next chunk,
    writing the last one) overlaps the device's work on the current chunk: JAX dispatch is
    asynchronous. ``progress(done, total, info)`` after each chunk (scenarios); ``pause``
    sleeps after each chunk (tests of kill-and-resume only). ``stop() -> bool`` is asked
    before each chunk is started: once True, the chunk in flight is finished and written and
    no other starts (``stopped`` in the result; the rest resumes with ``resume``).

    Returns timing in s: ``wall_s``; ``gen_s`` (generating scenarios on the host),
    ``sim_s`` (dispatching and waiting for the devices: the simulation), ``write_s``
    (columns and atomic chunk files); and ``chunks_run``, ``chunks_skipped``,
    ``scenarios_run``, ``chunks_recomputed`` (``{chunk: why}``: files on disk that failed
    verification: damaged, unfinished, another chunk's or another sweep's), ``stopped``,
    ``chunks_left`` (this process's chunks not written). A full disk raises ``OSError``
    naming the folder; every chunk written before stays valid. The host overhead
    is ``wall_s - sim_s``. A lock file refuses a second run of this process's share into
    ``out`` (a killed run's lock is taken over).
    """
    out = io.writable_folder(out, "sweep output folder")
    with io.FolderLock(lock_path(out, process_id)):
        out = prepare_out(spec, out, resume) if process_id == 0 else wait_for_manifest(spec, out)
        return _run_chunks(spec, out, process_id, num_processes, progress, pause, stop)


def chunks_to_run(spec: SweepSpec, out, mine: list[int]) -> tuple[list[int], dict]:
    """``(chunks of mine to run, {chunk: why}`` of those on disk that failed verification and
    were removed), after removing what a killed write of mine left behind."""
    remove_temporaries(out, mine)
    started = [c for c in mine if chunk_path(out, c).exists() or checksum_path(out, c).exists()]
    damaged = bad_chunks(spec, out, started)  # verified before they are trusted
    for c in damaged:
        discard_chunk(out, c)
    return [c for c in mine if c in damaged or c not in started], damaged


def _run_chunks(spec: SweepSpec, out, process_id: int, num_processes: int, progress, pause: float, stop) -> dict:
    mine = my_chunks(spec.n_chunks, process_id, num_processes)
    todo, damaged = chunks_to_run(spec, out, mine)
    skipped = len(mine) - len(todo)
    size = lambda c: chunk_rows(spec, c)[2] - chunk_rows(spec, c)[1]  # noqa: E731
    total = sum(size(c) for c in mine)
    t0 = time.perf_counter()
    wait_s = write_s = gen_s = dispatch_s = 0.0
    run_scen = 0
    done = total - sum(size(c) for c in todo)
    pending, written = None, []

    def finish(item):
        nonlocal wait_s, write_s, run_scen, done
        c, handle = item
        t = time.perf_counter()
        cols = finish_chunk(spec, *handle)
        t2 = time.perf_counter()
        write_chunk(spec, out, c, cols)
        written.append(c)
        t3 = time.perf_counter()
        wait_s += t2 - t
        write_s += t3 - t2
        run_scen += handle[2]
        done += handle[2]
        if progress is not None:
            rate = run_scen / (time.perf_counter() - t0)
            progress(done, total, {"scen/s": f"{rate:.3g}", "scen-steps/s": f"{rate * spec.steps:.3g}"})
        if pause:
            time.sleep(pause)

    for c in todo:
        if stop is not None and stop():
            break
        t = time.perf_counter()
        generated = chunk_scenarios(spec, c)
        t2 = time.perf_counter()
        handle = start_chunk(spec, c, generated)
        gen_s += t2 - t
        dispatch_s += time.perf_counter() - t2
        if pending is not None:
            finish(pending)
        pending = (c, handle)
    if pending is not None:
        finish(pending)
    wall = time.perf_counter() - t0
    return dict(
        chunks_run=len(written),
        chunks_skipped=skipped,
        chunks_recomputed=damaged,
        scenarios_run=run_scen,
        wall_s=wall,
        gen_s=gen_s,
        sim_s=dispatch_s + wait_s,
        wait_s=wait_s,
        write_s=write_s,
        process_id=process_id,
        num_processes=num_processes,
        stopped=len(written) < len(todo),
        chunks_left=len(todo) - len(written),
    )
