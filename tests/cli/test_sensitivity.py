"""``jaxfdi sensitivity``'s own parts (host-level, no run): the ``--inject`` option and the signature
table. The command end to end shares the sensitivity runs' compiled programs, so it is run in
``tests/sensitivity/test_runs.py``."""

import numpy as np
import pytest

from jaxfdi.cli.sensitivity import parse_inject, table


def test_inject_takes_name_value_pairs_and_names_what_is_wrong():
    assert parse_inject(["E2=1e-3", " A1 =0.25", "Gx=-2e-3"], 3) == {"E2": 1e-3, "A1": 0.25, "Gx": -2e-3}
    assert parse_inject([], 3) == {}
    for items, message in (
        (["E2"], "--inject must look like NAME=VALUE"),
        (["Z9=1"], "--inject: unknown fault 'Z9'; known: A1, A2, A3, E1, E2, E3, Gx, Gy"),
        (["E2=big"], "--inject E2: the value must be a number, got 'big'"),
        (["E2=inf"], "--inject E2: the value must be finite"),
        (["E2=1", "E2=2"], "--inject E2 given twice"),
    ):
        with pytest.raises(ValueError, match=message.replace("(", r"\(")):
            parse_inject(items, 3)


def test_the_signature_table_marks_the_signature():
    sig = np.array([[True, False], [False, True]])
    normalised = np.array([[1.0, 1e-9], [0.02, 1.0]])
    lines = table(sig, normalised, ("x_c1_1", "r_gx"), ("A1", "E1"))
    body = [line for line in lines if line.startswith(("x_c1_1", "r_gx"))]
    assert len(body) == 2 and "A1" in lines[0] and "E1" in lines[0]
    assert body[0].split()[1:] == ["X", "1.00", "."]  # X with its normalised RMS in the signature, "." not
    assert body[1].split()[1:] == [".", "X", "1.00"]
