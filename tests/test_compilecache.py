"""``jaxfdi.compilecache``: the command's persistent compilation cache, one public call for a
script; a second process reads the first one's programs back."""

import subprocess
import sys
from pathlib import Path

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
