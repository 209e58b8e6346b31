"""Comparison helpers shared by the tests.

XLA promises bitwise-equal results only for the same program on the same machine: the
same shapes, the same device count. Across batch sizes, padding, device counts or CPU
vector widths it may vectorise sums differently, so floats agree to rounding only.
"""

from __future__ import annotations

import dataclasses

import numpy as np


def float_tolerance(dtype) -> float:
    """Relative tolerance for values built from a few thousand rounded operations of ``dtype``
    inside feedback loops (observer, controller), which amplify a last-bit difference."""
    return 1e4 * float(np.finfo(dtype).eps)


def assert_fields_close(a, b, *, rows=None, exact: bool = False, skip=()) -> None:
    """Every field of the dataclasses ``a`` and ``b`` (``b`` optionally compared with ``a[rows]``):
    integer and boolean fields (events, counts) equal, floating fields equal where
    ``exact`` (same program, same shapes), else to ``float_tolerance`` of their dtype
    (relative, and absolute on the field's scale), NaN and inf in the same places."""
    for f in dataclasses.fields(a):
        if f.name in skip:
            continue
        x, y = np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name))
        if rows is not None:
            x = x[rows]
        if exact or not np.issubdtype(x.dtype, np.floating):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
            continue
        tol = float_tolerance(x.dtype)
        finite = x[np.isfinite(x)]
        scale = float(np.max(np.abs(finite))) if finite.size else 1.0
        np.testing.assert_allclose(x, y, rtol=tol, atol=tol * max(scale, 1e-30), err_msg=f.name)


def signal_after_line(cmd: list, marker: str, signum, env: dict, timeout: float = 300) -> tuple:
    """Runs ``cmd``, sends it ``signum`` once a line of its stdout holds ``marker`` and waits
    for it to end: ``(return code, stdout, stderr)``. A process that ends before printing
    ``marker`` fails the test with its stderr."""
    import subprocess
    import time

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    out, deadline = "", time.monotonic() + timeout
    while marker not in out and time.monotonic() < deadline:
        line = proc.stdout.readline()
        assert line, proc.stderr.read()[-3000:]
        out += line
    proc.send_signal(signum)
    rest, err = proc.communicate(timeout=timeout)
    return proc.returncode, out + rest, err
