"""Compiled programs kept on disk between processes (XLA's persistent compilation cache).

Most of the time to a first result is XLA compiling (docs/performance.md, "Time to a first
result"); a second process that compiles the same program with the same flags reads it back
instead. The ``jaxfdi`` command switches this on itself; a script calls
``enable_compilation_cache()`` once, before its first JAX call that compiles. Layer 1.
"""

from __future__ import annotations

import os

import jax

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
    except (OSError, AttributeError):
        return None
    return folder
