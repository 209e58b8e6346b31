"""Tests run on CPU in float64 (numerical checks against closed forms and numpy references)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
