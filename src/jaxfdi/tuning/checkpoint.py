"""Checkpoints of a tuning run: the whole state of the Adam loop between two iterations, in one
atomically written file that carries its checksum and the identity of the run it belongs to."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi import io
from jaxfdi._validation import check_positive_int
from jaxfdi.batching import Progress

FORMAT = "jaxfdi-tune-checkpoint-1"


class TuneStopped(Exception):
    """``tune`` stopped because its ``stop()`` said so: ``iterations_done`` finished
    iterations, ``checkpoint`` the file that holds the state to resume from (None: no
    checkpoint was asked for, the state is lost)."""

    def __init__(self, iterations_done: int, checkpoint: Path | None):
        where = f"; its state is in {checkpoint}" if checkpoint is not None else " (no checkpoint: nothing to resume)"
        super().__init__(f"tuning stopped after {iterations_done} iterations{where}")
        self.iterations_done = iterations_done
        self.checkpoint = checkpoint


@dataclasses.dataclass(frozen=True)
class TrainState:
    """The Adam loop between iterations (host values).

    Attributes:
      next_iteration: the iteration to run next; it also fixes the random streams (minibatch
        ``i`` and the re-calibration at ``i`` are drawn from ``seeds.stream_seed(seed, ..., i)``)
        and, with ``seconds``, the schedules' position.
      log_params: ``{name: (J,) array}`` the optimised numbers in log space (the loop's dtype).
      opt_leaves: the optax state's leaves in tree order (counts, moments, finiteness guard).
      threshold_scale: (J,) the last re-calibration's ratio, float64.
      scenario_steps: scenario-steps simulated so far.
      seconds: optimisation time used so far, s (a budget continues from it).
      history: the per-iteration records so far.
      finished: the loop is over (iterations or budget); only the calibration is left.
    """

    next_iteration: int
    log_params: dict
    opt_leaves: list
    threshold_scale: np.ndarray
    scenario_steps: int
    seconds: float
    history: list
    finished: bool = False


def run_identity(config, base, arm, dtype) -> dict:
    """What fixes a tuning run's iterates: every ``TuneConfig`` field, the start parameters, the
    arm, the dtype and JAX's x64 switch, as plain JSON values."""
    return io.jsonable(
        dict(
            config=dataclasses.asdict(config),
            start=io.params_to_dict(base),
            arm=io.params_to_dict(arm),
            dtype=str(jnp.dtype(dtype)),
            x64=bool(jax.config.jax_enable_x64),
        )
    )


def identity_hash(identity: dict) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def save_checkpoint(path, state: TrainState, identity: dict) -> Path:
    """Writes ``state`` atomically (a reader sees the previous checkpoint or this one)."""
    meta = dict(
        format=FORMAT,
        identity=identity,
        identity_hash=identity_hash(identity),
        next_iteration=state.next_iteration,
        scenario_steps=state.scenario_steps,
        seconds=state.seconds,
        finished=state.finished,
        log_names=sorted(state.log_params),
        n_opt_leaves=len(state.opt_leaves),
    )
    arrays = {
        "meta": np.asarray(json.dumps(meta)),
        "history": np.asarray(json.dumps(state.history)),  # NaN stays NaN (not strict JSON)
        "threshold_scale": np.asarray(state.threshold_scale, np.float64),
        **{f"log_{k}": np.asarray(v) for k, v in state.log_params.items()},
        **{f"opt_{i:04d}": np.asarray(v) for i, v in enumerate(state.opt_leaves)},
    }
    return io.save_checked_npz(path, **arrays)


def load_checkpoint(path, identity: dict) -> TrainState:
    """The state in ``path``, verified: its checksum, and that it belongs to the run of
    ``identity`` (``ValueError`` naming the file, and the differing settings of another run)."""
    arrays = io.load_checked_npz(path, "tuning checkpoint", "meta", "remove it to start over")
    meta = json.loads(str(arrays["meta"]))
    if meta.get("format") != FORMAT:
        raise ValueError(f"tuning checkpoint {path} has format {meta.get('format')!r}, not {FORMAT!r}")
    if meta["identity_hash"] != identity_hash(identity):
        raise ValueError(
            f"tuning checkpoint {path} belongs to another tuning run ({io.shown_differences(meta['identity'], identity)}); resume with the settings it was written with, or remove it to start over"
        )
    return TrainState(
        next_iteration=int(meta["next_iteration"]),
        log_params={k: arrays[f"log_{k}"] for k in meta["log_names"]},
        opt_leaves=[arrays[f"opt_{i:04d}"] for i in range(meta["n_opt_leaves"])],
        threshold_scale=arrays["threshold_scale"],
        scenario_steps=int(meta["scenario_steps"]),
        seconds=float(meta["seconds"]),
        history=json.loads(str(arrays["history"])),
        finished=bool(meta["finished"]),
    )


def restore_optimiser(state: TrainState, log_params: dict, opt_state):
    """``(log_params, opt_state)`` of ``state`` with the dtypes and tree of the fresh ones
    (``ValueError`` when the saved state does not fit them: another optimiser or arm)."""
    leaves, tree = jax.tree_util.tree_flatten(opt_state)
    fits = set(state.log_params) == set(log_params) and len(state.opt_leaves) == len(leaves)
    fits = fits and all(np.shape(a) == np.shape(b) for a, b in zip(state.opt_leaves, leaves))
    if not fits:
        raise ValueError("the tuning checkpoint's optimiser state does not fit this run (another optimiser or parameter set)")
    restored = [jnp.asarray(a, dtype=b.dtype) for a, b in zip(state.opt_leaves, leaves)]
    params = {k: jnp.asarray(state.log_params[k], dtype=v.dtype) for k, v in log_params.items()}
    return params, jax.tree_util.tree_unflatten(tree, restored)


@dataclasses.dataclass(frozen=True)
class Checkpoints:
    """Where ``train`` keeps its state: ``path`` (one file, replaced atomically), every
    ``every`` iterations, when it stops and when its loop ends; ``identity`` the run's
    (``checkpoint.run_identity``), refused on resume by another run."""

    path: Path
    every: int
    identity: dict

    def save(self, state: TrainState) -> None:
        save_checkpoint(self.path, state, self.identity)


def open_checkpoint(path, every: int, resume: bool, identity: dict) -> tuple[Checkpoints | None, TrainState | None]:
    """``(Checkpoints, state to resume from or None)`` for ``tune``'s checkpoint arguments,
    checked before any work (the folder writable, no earlier run's file overwritten)."""
    check_positive_int("checkpoint_every", every)
    if path is None:
        if resume:
            raise ValueError("resume needs a checkpoint file to resume from")
        return None, None
    path = Path(path)
    io.writable_folder(path.parent, "the folder of the tuning checkpoint")
    for leftover in path.parent.glob(f".{path.name}.*.tmp"):  # a write cut short by a kill: never read
        leftover.unlink(missing_ok=True)
    if path.is_dir():
        raise ValueError(f"the tuning checkpoint {path} is a folder; give a file")
    if path.exists() and not resume:
        raise ValueError(f"the tuning checkpoint {path} exists (an earlier run's); resume it, or remove it to start over")
    state = load_checkpoint(path, identity) if resume and path.exists() else None
    return Checkpoints(path, every, identity), state


def checkpoint_lock(path):
    """A context that holds ``path``'s lock file (``.NAME.lock`` beside it, ``io.FolderLock``)
    while a run writes the checkpoint: a second run resuming the same checkpoint at the same
    time is refused with a ``ValueError`` naming the process that holds it; a killed run's lock
    is taken over. ``None`` (no checkpoint): nothing to hold."""
    if path is None:
        return contextlib.nullcontext()
    path = Path(path)
    io.writable_folder(path.parent, "the folder of the tuning checkpoint")
    return io.FolderLock(path.with_name(f".{path.name}.lock"))


def stoppable(progress: Progress | None, stop, iterations: int, checkpoint) -> Progress | None:
    """``progress`` that raises ``TuneStopped`` once ``stop()`` is True (the chunks of the final
    calibration: its loop's state is saved already)."""
    if stop is None:
        return progress

    def call(done, total, info):
        if progress is not None:
            progress(done, total, info)
        if stop():
            raise TuneStopped(iterations, None if checkpoint is None else Path(checkpoint))

    return call
