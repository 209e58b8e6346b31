"""``jaxfdi.compilecache``: the command's persistent compilation cache, one public call for a
script; a second process reads the first one's programs back."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_compilation_cache_follows_jaxfdi_cache_and_is_documented(tmp_path):
    # the command's cache is the public call a script makes; a second process reads the first
    # one's program back instead of compiling it
    code = (
        "import sys, jax, jax.numpy as jnp, jaxfdi.cli\n"
        "assert sys.modules['jaxfdi.cli.main'].enable_compilation_cache is jaxfdi.enable_compilation_cache\n"
        "print(jaxfdi.enable_compilation_cache(), jax.config.jax_compilation_cache_dir)\n"
        "jaxfdi.compilecache.MIN_COMPILE_SECONDS = 0.0; jaxfdi.enable_compilation_cache()\n"
        "f = jax.jit(lambda x: jnp.sin(x) * 3.0 + jnp.cos(x) ** 2)\n"
        "print(f.lower(jnp.ones(7)).compile()(jnp.ones(7))[0])\n"
    )
    env = dict(__import__("os").environ, JAXFDI_CACHE=str(tmp_path / "cache"), JAX_PLATFORMS="cpu")
    first = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout.split()
    assert first[:2] == [str(tmp_path / "cache")] * 2 and (tmp_path / "cache").is_dir()
    entries = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert entries, "nothing written"
    second = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout.split()
    assert second == first and sorted(p.name for p in (tmp_path / "cache").iterdir()) == entries  # read back, not written again
    (tmp_path / "ro").write_text("a file where the folder should be")
    code = "import jaxfdi; print(jaxfdi.enable_compilation_cache(__import__('sys').argv[1] + '/sub'))"
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "ro")], capture_output=True, text=True, env=env, check=True).stdout.strip()
    assert out == "None"  # cannot be used: the run goes on without it
    readme = (ROOT / "README.md").read_text()
    assert "JAXFDI_CACHE" in readme and "~/.cache/jaxfdi/xla" in readme and "rm -rf ~/.cache/jaxfdi/xla" in readme


def test_saved_programs_give_the_numbers_of_the_program_and_a_later_process_does_not_trace_them(tmp_path):
    # in this process, the plain run's program with the saved exports alone (XLA's cache stays
    # off here: tests/conftest.py); a "later process" is the in-memory programs dropped
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxfdi
    from jaxfdi.compilecache import enable_saved_programs
    from jaxfdi.sim import run

    sc = jaxfdi.sample_scenarios(4, seed=5, faults=jaxfdi.all_fault_matrices(3)[1:], onset_range=(0.05, 0.1), duration_range=(0.1, 0.2))

    def simulate():
        return jax.tree_util.tree_leaves(jaxfdi.simulate(sc, n_steps=250, dtype=jnp.float64))

    plain = simulate()
    traced = []
    listen = lambda event, secs, fun_name="", **kw: traced.append(fun_name) if event.endswith("jaxpr_trace_duration") else None  # noqa: E731
    try:
        enable_saved_programs(tmp_path)
        run.compiled_runner.cache_clear()
        first = simulate()  # exported, written, then run from the export
        files = sorted(p.name for p in tmp_path.iterdir())
        assert len(files) == 1 and files[0].endswith(".jaxprog"), files
        for x, y in zip(first, plain, strict=True):  # the export's wrapper is another program to XLA: float64 rounding
            np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-12, atol=1e-12, equal_nan=True)
        run.compiled_runner.cache_clear()
        jax.monitoring.register_event_duration_secs_listener(listen)
        try:
            again = simulate()
        finally:
            jax.monitoring.unregister_event_duration_listener(listen)
        assert not {"local", "exported_body"} & set(traced), traced  # neither the program nor an export traced
        assert sorted(p.name for p in tmp_path.iterdir()) == files  # read, not written again
        for x, y in zip(again, first, strict=True):  # the same export: the same program
            np.testing.assert_array_equal(x, y)
        (tmp_path / files[0]).write_bytes(b"not an export")  # unreadable: exported again
        run.compiled_runner.cache_clear()
        for x, y in zip(simulate(), first, strict=True):
            np.testing.assert_array_equal(x, y)
        assert (tmp_path / files[0]).stat().st_size > 100
    finally:
        enable_saved_programs(None)
        run.compiled_runner.cache_clear()


SUPERVISED = """
import hashlib, sys, jax, numpy as np, jaxfdi
traced = []
jax.monitoring.register_event_duration_secs_listener(lambda event, secs, fun_name="", **kw: traced.append(fun_name) if event.endswith("jaxpr_trace_duration") else None)
jaxfdi.enable_compilation_cache()
sc = jaxfdi.sample_scenarios(4, seed=5, faults=jaxfdi.all_fault_matrices(3)[1:], onset_range=(0.05, 0.1), duration_range=(0.1, 0.2))
m = jaxfdi.simulate(sc, n_steps=250, supervisor=jaxfdi.Supervisor())
rng = np.random.default_rng(3)
near = jaxfdi.nearest_reachable(jaxfdi.Arm(), jaxfdi.Lock(rng.uniform(size=(40, 3)) < 0.5, rng.uniform(0, 1.5, (40, 3))), rng.uniform(-1.5, 2.5, (40, 2)))
digest = hashlib.sha256(b"".join(np.asarray(x).tobytes() for x in jax.tree_util.tree_leaves((m, near)))).hexdigest()
print(digest, traced.count("exported_body"), sorted({"segment", "setup", "end", "answer", "solve_rows"} & set(traced)))
"""


def test_a_later_process_reads_the_supervised_programs_and_the_solver_back(tmp_path):
    # two processes with one cache folder, as two runs of a script: the second traces none of
    # the supervised run's programs nor the nearest-point solver, and gives bitwise the first's numbers
    env = dict(__import__("os").environ, JAXFDI_CACHE=str(tmp_path / "cache"), JAX_PLATFORMS="cpu")
    outs = [
        subprocess.run([sys.executable, "-c", SUPERVISED], capture_output=True, text=True, env=env, check=True, timeout=600).stdout.split(None, 1)
        for _ in range(2)
    ]
    saved = sorted((tmp_path / "cache" / "jaxfdi-programs").iterdir())
    assert len(saved) >= 5, saved  # setup, segment, finish, the tick solver, solve_rows
    assert outs[0][1] == f"{len(saved)} []\n", outs  # the first exported each (traced as the export, not as itself)
    assert outs[1] == [outs[0][0], "0 []\n"], outs  # the second traced nothing of them


def test_a_program_jax_cannot_export_runs_as_written_and_saves_nothing(tmp_path):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxfdi.compilecache import SavedProgram, enable_saved_programs

    def host_sine(x):  # a host callback: jax.export refuses it (no compatibility guarantee)
        return jax.pure_callback(np.sin, jax.ShapeDtypeStruct(x.shape, x.dtype), x) * 2.0

    program = SavedProgram(host_sine, "test.host_sine")
    x = jnp.linspace(0.0, 1.0, 5)
    try:
        enable_saved_programs(tmp_path)
        with pytest.warns(RuntimeWarning, match=r"test.host_sine is not saved between processes \(.*\); it runs as written"):
            got = program(x)
        assert list(tmp_path.iterdir()) == []
        np.testing.assert_allclose(got, 2.0 * np.sin(np.linspace(0.0, 1.0, 5)), rtol=1e-15)
        np.testing.assert_array_equal(program(x), got)  # the fallback is kept for the signature
    finally:
        enable_saved_programs(None)


def test_a_saved_program_is_another_file_for_other_sources_settings_or_arguments(tmp_path, monkeypatch):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxfdi import compilecache

    def files():
        return len(list(tmp_path.iterdir()))

    def run(x):  # a fresh program each time: as a new process, only the files are shared
        return compilecache.SavedProgram(lambda v: v * 2.0 + 1.0, "test.affine")(x)

    x = jnp.arange(3.0)
    try:
        compilecache.enable_saved_programs(tmp_path)
        np.testing.assert_array_equal(run(x), np.arange(3.0) * 2 + 1)
        assert files() == 1
        run(x + 1.0)  # other numbers, the same program
        assert files() == 1
        run(jnp.arange(4.0))  # another shape
        assert files() == 2
        with jax.numpy_rank_promotion("warn"):  # a setting that changes what is traced (TRACE_CONFIG)
            run(x)
        assert files() == 3
        monkeypatch.setattr(compilecache, "source_hash", lambda: "edited sources")
        run(x)
        assert files() == 4
    finally:
        compilecache.enable_saved_programs(None)
