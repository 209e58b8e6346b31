"""Fixed-size chunks along the leading (scenario) axis of a pytree of arrays.

Padding every chunk to one size keeps one compiled shape for any number of rows; library
functions that loop over chunks report through an optional ``progress`` callback
``progress(done, total, info)`` (rows or iterations done, the total or None, a dict of
figures to show), which the command line turns into a progress bar.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import numpy as np

Progress = Callable[[int, "int | None", dict], None]


def n_rows(tree) -> int:
    """Length of the common leading axis."""
    return int(np.shape(jax.tree_util.tree_leaves(tree)[0])[0])


def pad_to(tree, size: int):
    """Pads the leading axis to exactly ``size`` rows by repeating the last row.

    Args:
      tree: arrays with a common leading axis ``n <= size``.
      size: the target number of rows.
    Returns:
      the padded tree (numpy arrays); rows ``n:`` are copies of row ``n - 1``.
    """
    n = n_rows(tree)
    if n > size:
        raise ValueError(f"pad_to: batch of {n} rows is larger than the chunk size {size}")
    if n == size:
        return tree
    return jax.tree_util.tree_map(lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[-1:], size - n, axis=0)]), tree)


def pad_batch(tree, multiple: int):
    """Pads the leading axis to a multiple of ``multiple``; returns ``(padded, original size)``."""
    size = n_rows(tree)
    return pad_to(tree, -(-size // multiple) * multiple), size


def take_rows(tree, index):
    """Rows ``index`` of a batched ``Metrics`` or ``Trajectory`` (a trajectory keeps its time axis)."""
    picked = jax.tree_util.tree_map(lambda x: np.asarray(x)[index], tree)
    return dataclasses.replace(picked, t=np.asarray(tree.t)) if hasattr(tree, "t") else picked


def map_chunks(fn, tree, size: int, *, progress: Progress | None = None):
    """``fn`` over ``tree`` in chunks of ``size`` rows (the last one padded), results joined.

    Args:
      fn: maps a chunk (``size`` rows) to a pytree of arrays with the same leading axis.
      tree: the inputs, leading axis ``n`` (a batch shorter than ``size`` is padded too, so
        every call has one shape).
    Returns:
      ``fn``'s pytree with ``n`` rows, as numpy arrays.
    """
    n = n_rows(tree)
    size = max(1, int(size))
    parts = []
    for lo in range(0, n, size):
        chunk = pad_to(jax.tree_util.tree_map(lambda x, lo=lo: np.asarray(x)[lo : lo + size], tree), size)
        k = min(size, n - lo)
        parts.append(jax.tree_util.tree_map(lambda x, k=k: np.asarray(x)[:k], jax.device_get(fn(chunk))))
        if progress is not None:
            progress(lo + k, n, {})
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *parts)
