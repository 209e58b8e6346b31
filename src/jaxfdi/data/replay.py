"""Offline FDI on recordings: the recorded commands and encoder readings fed sample by sample
through a residual generator (``SimParams.generator``, the paper's observer by default) and the
detector, as the simulator's step runs them (``jaxfdi.sim.loop``), one recording unbatched and
``vmap`` over a padded batch with its mask.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import as_float_array, check_dtype
from jaxfdi.batching import pad_batch
from jaxfdi.core.detection import detector_init, detector_update
from jaxfdi.core.diagnosis import measured_joints
from jaxfdi.data.recording import UNIFORM, Recording, pad_recordings
from jaxfdi.fusion import DIRECT, Layout
from jaxfdi.plants import step_consts
from jaxfdi.sim.devices import scenario_mesh, shard_scenarios, use_all_cores
from jaxfdi.sim.params import SimParams, check_params, default_params
from jaxfdi.sim.run import cast_floats


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Replay:
    """What the FDI structure concluded on each recording of a batch of ``B`` (``N`` samples
    of the padded batch, ``J`` joints). Times in s, ``inf`` where there was no alarm.

    Attributes:
      residual: (B, N, J) the generator's residual per sample, in its unit (V for the paper's
        observer ``x_c1``); on padding, the last recorded sample's value.
      stat: (B, N, J) the detection statistic ``s`` (residual less the adaptive threshold).
      alarm: (B, N, J) bool, joint in alarm (latched) at each sample.
      alarm_time: (B, J) each joint's first alarm.
      isolated: (B, J) bool, the joints in alarm at the end (the isolated set).
      first_alarm: (B,) the first alarm on any joint.
      theta0_hat: (B, J) rad, the measured angle over the confirming samples of each alarm
        (the blocking position; nan where no alarm).
      mask: (B, N) bool, the recorded samples.
    """

    residual: jax.Array
    stat: jax.Array
    alarm: jax.Array
    alarm_time: jax.Array
    isolated: jax.Array
    first_alarm: jax.Array
    theta0_hat: jax.Array
    mask: jax.Array


def replay_one(params: SimParams, y, u, mask, theta0, layout: Layout = DIRECT):
    """One recording: readings ``y (N, J)`` rad, commands ``u (N, J)`` V, ``mask (N,)`` (False:
    padding, the state does not move), the generator's start at rest at ``theta0 (J,)`` rad.
    Returns ``(residual, stat, alarm) (N, J)`` each and the final ``DetectorState``."""
    generator, model, dt = params.generator, params.observer.model, params.dt
    n_steps, n_joints = y.shape
    consts = generator.consts(model, step_consts(model), dt)
    measured = jnp.asarray(measured_joints(params.diagnosis, n_joints))
    carry0 = (generator.init(model, consts, theta0), detector_init(n_joints, n_steps, y.dtype), jnp.zeros(n_joints, y.dtype))

    def body(carry, inputs):
        gen, det, r_last = carry
        y_n, u_n, valid, n = inputs
        # the FDI structure's angles: the encoders it uses, the generator's own angle elsewhere
        y_fdi = jnp.where(measured, y_n, generator.angle(gen))
        gen_next, r = generator.update(params.observer, consts, gen, y_fdi, u_n, dt, layout)
        margin = generator.margin(params.observer, consts, gen_next) if generator.has_margin else None
        det_next = detector_update(params.detector, det, r, u_n, y_fdi, n, n_steps, margin)
        keep = functools.partial(jax.tree_util.tree_map, lambda new, old: jnp.where(valid, new, old))
        gen_next, det_next, r = keep(gen_next, gen), keep(det_next, det), keep(r, r_last)
        return (gen_next, det_next, r), (r, det_next.stat, det_next.alarm_step <= n)

    steps = jnp.arange(n_steps, dtype=jnp.int32)
    (_, det, _), (residual, stat, alarm) = jax.lax.scan(body, carry0, (y, u, mask, steps))
    return residual, stat, alarm, det


@functools.partial(jax.jit, static_argnames=("layout",))
def replay_arrays(params: SimParams, y, u, mask, theta0, layout: Layout = DIRECT) -> Replay:
    """``replay`` on arrays: ``y, u (B, N, J)``, ``mask (B, N)``, ``theta0 (B, J)``, already
    checked and cast (the jitted program: only shapes and dtypes key its cache)."""
    run = jax.vmap(lambda y_, u_, m_, th_: replay_one(params, y_, u_, m_, th_, layout))
    residual, stat, alarm, det = run(y, u, mask, theta0)
    n_steps = y.shape[1]
    isolated = det.alarm_step < n_steps
    alarm_time = jnp.where(isolated, det.alarm_step.astype(y.dtype) * params.dt, jnp.inf)
    return Replay(residual, stat, alarm, alarm_time, isolated, jnp.min(alarm_time, axis=-1), det.theta0_hat, mask)


def replay(recordings, params: SimParams | None = None, *, theta0=None, dtype=jnp.float32, layout: Layout = DIRECT) -> Replay:
    """Runs the FDI structure of ``params`` (default ``default_params()``) offline on recordings.

    Args:
      recordings: a ``Recording`` (one, or a batch from ``pad_recordings`` /
        ``load_recordings``) or a list of them (padded here). They need the commands ``u`` in
        V (the residual generators take the voltage), ``J`` joints as ``params``, and the
        sample time ``params.dt`` (load them with ``dt=params.dt``).
      theta0: (J,) or (B, J) rad, where the generator starts at rest (default: each
        recording's first reading).
      dtype: ``jnp.float32`` (default) or ``jnp.float64`` (needs ``jax_enable_x64``).
      layout: the program's static ``jaxfdi.fusion.Layout``.
    Returns:
      ``Replay`` with a leading axis ``B`` for a batch or a list, none for one recording.

    On CPU it uses every core as ``simulate`` does (one device per core; ``JAXFDI_CPU=keep``
    opts out): a batch is split over the local devices, padded to a multiple of their count
    and the padding dropped again, so the alarms and their times do not depend on the device
    count (float32 residuals to the last bits: XLA vectorises other row counts differently).
    """
    use_all_cores()
    params = default_params() if params is None else params
    check_params(params)
    single = isinstance(recordings, Recording) and np.ndim(recordings.t) == 1
    rec = pad_recordings([recordings] if single else recordings) if single or not isinstance(recordings, Recording) else recordings
    where = rec.source[0] if len(set(rec.source)) == 1 else f"{rec.source[0]} (and {len(rec.source) - 1} more)"
    if rec.u is None:
        raise ValueError(f"{where}: replay needs the commands u1..uJ in V (the residual generators take the voltage); this recording has joint torques only")
    n_joints = np.shape(params.observer.k_r)[-1]
    if rec.n_joints != n_joints:
        raise ValueError(f"{where}: {rec.n_joints} joints, but params describe {n_joints}")
    dt = float(params.dt)
    if abs(rec.dt - dt) > UNIFORM * dt:
        raise ValueError(f"{where}: sampled every {rec.dt:.9g} s, but params.dt = {dt:.9g} s; load it with dt=params.dt (or use params of its rate)")
    dtype = check_dtype(dtype)
    y = np.asarray(rec.y)
    if theta0 is not None and np.shape(theta0) not in ((n_joints,), y[:, 0].shape):
        raise ValueError(f"theta0 must have shape ({n_joints},) or ({y.shape[0]}, {n_joints}) rad, got {np.shape(theta0)}")
    start = y[:, 0] if theta0 is None else np.broadcast_to(as_float_array("theta0", theta0), y[:, 0].shape)
    np_dtype = np.dtype(dtype)
    arrays = (y.astype(np_dtype), np.asarray(rec.u, np_dtype), np.asarray(rec.mask, bool), np.asarray(start, np_dtype))
    devices = jax.local_devices()
    size = len(y)
    if len(devices) > 1 and size > 1:  # rows of the batch over the devices (padding repeats the last recording)
        arrays, size = pad_batch(arrays, len(devices))
        arrays = shard_scenarios(arrays, scenario_mesh(devices))
    out = replay_arrays(cast_floats(params, dtype), *arrays, layout=layout)
    if len(out.mask) > size:
        out = jax.tree_util.tree_map(lambda x: x[:size], out)
    return jax.tree_util.tree_map(lambda x: x[0], out) if single else out
