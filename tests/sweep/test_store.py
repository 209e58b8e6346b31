"""``jaxfdi.sweep.store``: the run folder on disk, with hand-made chunk files (no simulation): the
manifest and its refusals, chunks verified by index, config hash, checksum and row count, the
missing ones listed, and the finished ones read back in order."""

import os
import shutil

import numpy as np
import pytest

from jaxfdi import io
from jaxfdi import sweep as sw
from jaxfdi.sweep import store
from sweep.cases import spec_of


def columns(spec, chunk, offset=0.0):
    _, first, stop = sw.chunk_rows(spec, chunk)
    return dict(index=np.arange(first, stop), value=np.arange(first, stop) + offset)


def test_the_manifest_is_written_once_and_guards_the_folder(tmp_path):
    spec = spec_of()
    out = tmp_path / "out"
    assert store.prepare_out(spec, out, resume=False) == out
    manifest = io.read_json(out / "manifest.json", "manifest")
    assert manifest["config_hash"] == spec.config_hash and manifest["n_chunks"] == spec.n_chunks == 2
    with pytest.raises(ValueError, match="already holds this sweep; resume it"):
        store.prepare_out(spec, out, resume=False)
    assert store.prepare_out(spec, out, resume=True) == out
    other = sw.load_sweep(dict(sweep=dict(name="other", samples=2)))
    with pytest.raises(ValueError, match="holds a different sweep"):
        store.prepare_out(other, out, resume=True)
    (tmp_path / "stray").mkdir()
    (tmp_path / "stray" / "x.txt").write_text("x")
    with pytest.raises(ValueError, match="has no manifest.json, so it holds no sweep to resume"):
        store.prepare_out(spec, tmp_path / "stray", resume=True)
    assert store.wait_for_manifest(spec, out, timeout=1.0) == out
    with pytest.raises(ValueError, match="process 0 wrote no"):
        store.wait_for_manifest(spec, tmp_path / "none", timeout=0.0)


def test_chunks_are_verified_and_read_back_in_order(tmp_path):
    spec = spec_of()
    out = store.prepare_out(spec, tmp_path / "out", resume=False)
    assert store.missing_chunks(spec, out) == [0, 1]
    store.write_chunk(spec, out, 1, columns(spec, 1))
    assert store.missing_chunks(spec, out) == [0] and store.bad_chunks(spec, out, [0, 1]) == {0: "missing"}
    with pytest.raises(ValueError, match="1 of 2 chunks are missing"):
        store.load_results(spec, out)
    store.write_chunk(spec, out, 0, columns(spec, 0))
    assert store.read_chunk(spec, out, 0)[1] is None and io.sha256(store.chunk_path(out, 0)) == store.checksum_path(out, 0).read_text().strip()
    res = store.load_results(spec, out)
    np.testing.assert_array_equal(res["index"], np.arange(12))
    np.testing.assert_array_equal(res["value"], np.arange(12.0))
    assert not any(k.startswith("meta_") for k in res)
    # each way a chunk file can be wrong, named
    shutil.copy(store.chunk_path(out, 0), store.chunk_path(out, 1))
    shutil.copy(store.checksum_path(out, 0), store.checksum_path(out, 1))
    assert store.read_chunk(spec, out, 1) == (None, "holds chunk 0, not 1")
    store.chunk_path(out, 1).write_bytes(b"garbage")
    assert store.read_chunk(spec, out, 1) == (None, "checksum mismatch (damaged or replaced)")
    store.checksum_path(out, 1).unlink()
    assert store.read_chunk(spec, out, 1) == (None, "unfinished (no checksum)")
    other = sw.load_sweep(dict(sweep=dict(name="other", samples=3, steps=100, chunk_size=6), scenario=spec.config["scenario"]))
    store.write_chunk(other, out, 1, columns(spec, 1))
    assert store.read_chunk(spec, out, 1) == (None, "belongs to another sweep (config hash differs)")
    store.write_chunk(spec, out, 1, dict(index=np.arange(3)))
    assert store.read_chunk(spec, out, 1) == (None, "has 3 rows, not 6")
    with pytest.raises(ValueError, match=r"1 chunk file\(s\) in .* cannot be used \(chunk 1: has 3 rows, not 6\)"):
        store.load_results(spec, out)
    store.discard_chunk(out, 1)
    assert not store.chunk_path(out, 1).exists() and store.missing_chunks(spec, out) == [1]


def test_waiting_for_the_other_processes_reports_progress(tmp_path):
    spec = spec_of()
    out = store.prepare_out(spec, tmp_path / "out", resume=False)
    store.write_chunk(spec, out, 0, columns(spec, 0))
    seen = []
    with pytest.raises(ValueError, match=r"1 of 2 chunks still missing after 0 s \(first: 1\)"):
        store.wait_for_chunks(spec, out, timeout=0.0, poll=0.0, progress=lambda d, t, i: seen.append((d, t)))
    assert seen == [(1, 2)]
    store.write_chunk(spec, out, 1, columns(spec, 1))
    store.wait_for_chunks(spec, out, timeout=0.0)
    assert store.lock_path(out, 3).name == ".lock-process-3" and os.path.dirname(store.chunk_path(out, 5)).endswith("chunks")
