"""Tests run on CPU in float64 (numerical checks against closed forms and numpy references)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jaxfdi  # noqa: E402,F401  (first: it sets jaxfdi's XLA CPU flags before jax starts)
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
