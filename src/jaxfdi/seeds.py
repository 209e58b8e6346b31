"""Named random streams from one user seed, so that no two uses of a seed overlap.

Each stream is ``numpy.random.SeedSequence(seed, spawn_key=(stream number, *index))``, the
child that ``SeedSequence(seed).spawn`` would give: statistically independent of every other
stream and index, with no hand-picked offsets.
"""

from __future__ import annotations

import numpy as np

from jaxfdi._validation import check_seed

STREAMS = (
    "replan_speeds",  # fault-free runs: re-plan speeds of the fast half
    "sweep_chunk",  # sweep: scenarios of one chunk (index: chunk within its params cell)
    "tune_faulty",  # tune: faulty part of minibatch i
    "tune_fault_free",  # tune: fault-free part of minibatch i
    "tune_recalibration",  # tune: re-calibration at iteration i
    "tune_calibration",  # tune: the final calibration
    "evaluation_faulty",  # held-out faulty batch
    "evaluation_fault_free",  # held-out fault-free batch
    "compare_sensor",  # compare: the sensor-fault runs of the held-out batch
    "com_mismatch",  # sample_scenarios: the coupled arms' centres of mass
    "mixed_faults",  # mixed_faults: the sensor biases' signs, sizes and directions
)


def stream(seed: int, name: str, *index: int) -> np.random.SeedSequence:
    """The ``SeedSequence`` of stream ``name`` (one of ``STREAMS``), entry ``index``."""
    if name not in STREAMS:
        raise ValueError(f"unknown random stream {name!r}; streams: {', '.join(STREAMS)}")
    return np.random.SeedSequence(int(check_seed("seed", seed)), spawn_key=(STREAMS.index(name), *map(int, index)))


def stream_seed(seed: int, name: str, *index: int) -> int:
    """An integer seed (< 2**32) drawn from stream ``name``, entry ``index``."""
    return int(stream(seed, name, *index).generate_state(1)[0])
