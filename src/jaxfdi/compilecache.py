"""Programs kept on disk between processes: XLA's persistent compilation cache, and the
traced form (``jax.export``) of the simulator's, the solver's and the tuner's largest programs.

Most of the time to a first result is XLA compiling (docs/performance.md, "Time to a first
result"); a second process that compiles the same program with the same flags reads it back
instead. The ``jaxfdi`` command switches this on itself; a script calls
``enable_compilation_cache()`` once, before its first JAX call that compiles. Layer 1.

XLA's cache skips a warm process's compile, not JAX's tracing and lowering, which were half
of a warm ``jaxfdi demo`` (docs/performance.md). A :class:`SavedProgram` wraps one of the
plain and supervised runs', the solvers' and the tuner's large programs: while saving is on
(:func:`enable_saved_programs`, which ``enable_compilation_cache`` calls), its first call with
concrete arguments of a new signature exports it (traced and lowered once, as a plain first
call is) and writes the export to disk; a later process with the same signature reads it back
and calls it without tracing. Both processes call the exported program, so their numbers come
from the same program. Under a user's trace, in a run of several processes (``jax.distributed``)
or with saving off, the wrapped function is called as it is.

A saved program is keyed by what makes it: its name and static settings (``key``), the
arguments' tree, shapes, dtypes and shardings, the JAX and jaxlib versions, the JAX settings
that change a trace (``TRACE_CONFIG``), ``XLA_FLAGS``, the devices, and a hash of jaxfdi's own
source files, so an edited source never reads an old program back.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import pickle
import tempfile
import warnings
from pathlib import Path

import jax
import jaxlib
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec, SingleDeviceSharding

# every program: the demo's 126 programs that compile in under 1 s (tiny eager ones) cost a
# warm run 5.5 s of compiling, read back they cost little (docs/performance.md); 0.8 MB more
MIN_COMPILE_SECONDS = 0.0


def cache_dir() -> str:
    """The folder: ``$JAXFDI_CACHE``, else ``~/.cache/jaxfdi/xla``."""
    return os.environ.get("JAXFDI_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "jaxfdi", "xla")


def enable_compilation_cache(path: str | os.PathLike | None = None) -> str | None:
    """Keeps every program that takes at least ``MIN_COMPILE_SECONDS`` (0: all) to compile in ``path``
    (default ``cache_dir()``), so a later process skips that compile. Returns the folder, or
    None where it cannot be used (a read-only home, a JAX without the cache): the run goes on
    without it.

    JAX keys each entry by the program, its compile options and the XLA flags. One worker of
    this project's test suite, which read a folder that processes with other device counts
    and flags were writing at the same time, aborted in XLA's deserialisation: give such
    set-ups folders of their own (``path`` or ``$JAXFDI_CACHE``).
    """
    folder = os.fspath(path) if path is not None else cache_dir()
    try:
        os.makedirs(folder, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
        # the exports are written with flatbuffers (jax's serialisation); without it, only XLA's cache
        enable_saved_programs(os.path.join(folder, "jaxfdi-programs") if importlib.util.find_spec("flatbuffers") else None)
    except (OSError, AttributeError):
        return None
    return folder


FORMAT = "jaxfdi-saved-program-1"
# JAX settings that change what a function traces to (dtypes, random bits, matmul precision)
TRACE_CONFIG = (
    "jax_enable_x64",
    "jax_default_matmul_precision",
    "jax_threefry_partitionable",
    "jax_default_prng_impl",
    "jax_numpy_dtype_promotion",
    "jax_numpy_rank_promotion",
)
_state = {"folder": None}


def enable_saved_programs(folder: str | os.PathLike | None) -> None:
    """Saves and reads the wrapped programs' exports in ``folder`` (None: off). Like XLA's
    cache folder, it is trusted: its files are unpickled."""
    _state["folder"] = None if folder is None else Path(folder)


def saved_programs_folder() -> Path | None:
    """The folder saved programs are kept in, or None when saving is off."""
    return _state["folder"]


@functools.cache
def source_hash() -> str:
    """sha256 of jaxfdi's Python sources (their paths and bytes)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


HOST = (np.ndarray, np.generic)  # host values a saved program takes (as jit does): numpy arrays and scalars


class SavedProgram:
    """``jax.jit(fn, ...)`` with its exports kept on disk.

    Args:
      fn:      a function of arrays, not jitted (static settings are in ``fn``).
      key:     text that names ``fn``'s static settings, unique among the saved programs.
      mesh:    the mesh of ``fn``'s shardings (its outputs are placed on it), or None.
      donate:  argument indices donated, as ``jax.jit``'s ``donate_argnums`` of ``fn``.
      options: XLA compiler options of ``fn`` as ``(name, value)`` pairs.
    """

    def __init__(self, fn, key: str, mesh=None, donate: tuple = (), options: tuple = ()):
        self.fn, self.key, self.mesh, self.donate, self.options = fn, key, mesh, tuple(donate), tuple(options)
        self.jitted = jax.jit(fn, compiler_options=dict(options), donate_argnums=self.donate)
        self.programs: dict = {}

    def trace(self, *args):
        """``jax.jit``'s ``trace`` of the program as written (for inspection)."""
        return self.jitted.trace(*args)

    def lower(self, *args):
        """``jax.jit``'s ``lower`` of the program as written (for inspection)."""
        return self.jitted.lower(*args)

    def __call__(self, *args):
        folder = saved_programs_folder()
        leaves, in_tree = jax.tree_util.tree_flatten(args)
        # one process: a multi-host run's global arrays are left to jit as they are
        if (
            folder is None
            or jax.process_count() > 1
            or not all(isinstance(x, HOST) or (isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer)) for x in leaves)
        ):
            return self.jitted(*args)
        mesh = (
            self.mesh
            if self.mesh is not None
            else next((x.sharding.mesh for x in leaves if isinstance(x, jax.Array) and x.committed and isinstance(x.sharding, NamedSharding)), None)
        )
        shardings = tuple(_sharding(x, mesh) for x in leaves)
        sig = (in_tree, tuple((x.shape, x.dtype, getattr(x, "weak_type", False), _placement(s)) for x, s in zip(leaves, shardings, strict=True)))
        program = self.programs.get(sig)
        if program is None:
            program = self.programs[sig] = self._load(folder, leaves, in_tree, shardings, mesh, sig)
        return program(leaves)

    def _file(self, folder: Path, sig) -> Path:
        devices = [(d.id, d.platform, d.device_kind) for d in jax.devices()]
        config = [getattr(jax.config, name, None) for name in TRACE_CONFIG]
        text = repr(
            (FORMAT, self.key, str(sig[0]), sig[1], self.options, jax.__version__, jaxlib.__version__, os.environ.get("XLA_FLAGS", ""), devices, config)
        )
        return folder / f"{hashlib.sha256((text + source_hash()).encode()).hexdigest()}.jaxprog"

    def _load(self, folder: Path, leaves, in_tree, shardings, mesh, sig):
        """The program of a signature, a function of the argument leaves: the export read back
        or made and written, else (JAX cannot export it) the program as written."""
        path = self._file(folder, sig)
        exported = out_tree = None
        try:
            blob = pickle.loads(path.read_bytes())
            if blob.get("format") == FORMAT:
                exported, out_tree = jax.export.deserialize(blob["exported"]), blob["out_tree"]
        except (OSError, pickle.UnpicklingError, EOFError, KeyError, ValueError, TypeError, AttributeError):
            exported = None  # none yet, or unreadable: export again
        if exported is None:
            try:
                exported, out_tree = self._export(leaves, in_tree, shardings)
                blob = dict(format=FORMAT, key=self.key, signature=repr(sig), exported=exported.serialize(), out_tree=out_tree)
            except Exception as exc:  # noqa: BLE001 (a program jax cannot export here, e.g. a backend's custom call: run it as it is)
                warnings.warn(
                    f"jaxfdi: {self.key.partition('(')[0]} is not saved between processes ({type(exc).__name__}: {exc}); it runs as written",
                    RuntimeWarning,
                    stacklevel=3,
                )
                return lambda xs: self.jitted(*jax.tree_util.tree_unflatten(in_tree, xs))
            _write_atomically(path, pickle.dumps(blob))
        donate = tuple(i for i, leaf_arg in enumerate(_leaf_args(in_tree)) if leaf_arg in self.donate)
        kw = {} if mesh is None else dict(in_shardings=shardings, out_shardings=exported.out_shardings_jax(mesh))
        call = jax.jit(exported.call, donate_argnums=donate, compiler_options=dict(self.options), **kw)
        return lambda xs: jax.tree_util.tree_unflatten(out_tree, call(*xs))

    def _export(self, leaves, in_tree, shardings):
        trees = []

        def exported_body(*xs):  # its trace is the export's (jax.monitoring names it so)
            out = self.fn(*jax.tree_util.tree_unflatten(in_tree, xs))
            out_leaves, out_tree = jax.tree_util.tree_flatten(out)
            trees.append(out_tree)
            return tuple(out_leaves)

        specs = [jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s, weak_type=getattr(x, "weak_type", False)) for x, s in zip(leaves, shardings, strict=True)]
        exported = jax.export.export(jax.jit(exported_body, in_shardings=shardings))(*specs)
        return exported, trees[-1]


def _sharding(x, mesh):
    """Where ``x`` goes in: a committed device array stays where it is; a host value, or an
    array JAX may move, is replicated on ``mesh`` (or put on the default device)."""
    if isinstance(x, jax.Array) and (x.committed or mesh is None):
        return x.sharding
    return NamedSharding(mesh, PartitionSpec()) if mesh is not None else SingleDeviceSharding(jax.devices()[0])


def _placement(s) -> str:
    """A sharding as text, the same for equivalent ones: mesh axes of size 1 (a one-device
    mesh) split nothing, so they are left out of the partition spec."""
    if not isinstance(s, NamedSharding):
        return f"{type(s).__name__}|{sorted(d.id for d in s.device_set)}"
    sizes = dict(zip(s.mesh.axis_names, s.mesh.devices.shape, strict=True))
    spec = [tuple(n for n in (e if isinstance(e, tuple) else (e,)) if n is not None and sizes[n] > 1) for e in s.spec]
    while spec and not spec[-1]:
        spec.pop()
    return f"{spec}|{s.mesh.axis_names}|{s.mesh.devices.shape}|{[d.id for d in s.mesh.devices.flat]}"


def _leaf_args(in_tree) -> list[int]:
    """For each leaf of ``args`` (flattened as a tuple), the index of its argument."""
    children = in_tree.children()
    return [i for i, c in enumerate(children) for _ in range(c.num_leaves)]


def _write_atomically(path: Path, data: bytes) -> None:
    """``data`` to ``path`` through a temporary file renamed into place (``jaxfdi.io`` writes
    results the same way, a layer above this one); a folder that cannot be written is skipped."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError:  # a read-only or full folder: the run goes on, the next process exports again
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
