"""``jaxfdi.sim.lanes``: the compiled scan carries every per-joint array in the lane layout
(scenario axis minor) and moves no data between layouts inside the loop."""

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np

import jaxfdi
from jaxfdi.sim.loop import Features
from jaxfdi.sim.run import compiled_runner

ARM = jaxfdi.Arm()


def test_the_scan_keeps_scenarios_in_the_vector_lanes():
    """The compiled loop of the default program carries every per-joint array as (J, B), the
    scenario axis minor (jaxfdi.sim.lanes), and moves no data between layouts inside it."""
    sc = jaxfdi.sample_scenarios(8, seed=0, encoder_noise=0.0, gripper_noise=0.0)
    params = jaxfdi.default_params()
    fn = compiled_runner(tuple(jax.local_devices()[:1]), 50, False, Features(noise=False))
    sc = dataclasses.replace(sc, seed=np.asarray(sc.seed).astype(np.uint32))
    text = fn.lower(ARM, params, jax.tree_util.tree_map(jnp.asarray, sc)).compile().as_text()
    loop = next(line for line in text.splitlines() if " while(" in line)
    assert "[3,8]" in loop and "[8,3]" not in loop
    name = re.search(r"body=%([\w.\-]+)", loop).group(1)
    body = text[text.index(f"\n%{name} ") :]
    assert "transpose" not in body[: body.index("\n}\n")]
