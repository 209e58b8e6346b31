"""``jaxfdi.sweep.factors``: the ``[scenario]`` and ``[params]`` tables parsed into fixed, grid and
random factors, each refused with a message naming its key."""

import numpy as np
import pytest

from jaxfdi import Arm
from jaxfdi.sweep import factor_rule
from jaxfdi.sweep.factors import check_keys, numbers, parse_factor, parse_factors

ARM = Arm()


def factor(section, name, raw):
    return parse_factor(section, name, raw, factor_rule(section, name), 3, ARM)


def test_fixed_grid_and_random_values():
    f = factor("scenario", "onset", 0.3)
    assert (f.kind, f.key, f.per_joint) == ("fixed", "scenario.onset", False) and f.values.tolist() == [0.3]
    np.testing.assert_allclose(factor("scenario", "onset", {"start": 0.1, "stop": 0.5, "num": 5}).values[:, 0], np.linspace(0.1, 0.5, 5))
    np.testing.assert_allclose(factor("scenario", "encoder_noise", {"start": 1e-4, "stop": 1e-2, "num": 3, "log": True}).values[:, 0], [1e-4, 1e-3, 1e-2])
    g = factor("scenario", "onset", [0.1, 0.2])
    assert g.kind == "grid" and g.values.shape == (2, 1) and g.label(1) == "0.2"
    r = factor("scenario", "mismatch", {"low": 0.0, "high": 0.1})
    assert r.kind == "random" and r.low.tolist() == [0.0] and r.high.tolist() == [0.1]
    fault = factor("scenario", "fault", [[0, 1, 0], [1, 0, 1]])
    assert fault.per_joint and fault.values.shape == (2, 3) and [fault.label(i) for i in range(2)] == ["J2", "J1+J3"]
    assert factor("scenario", "fault", "all").values.shape == (8, 3)
    k = factor("params", "k_r", {"values": [10.0, [10.0, 20.0, 30.0]]})
    np.testing.assert_array_equal(k.values, [[10.0, 10.0, 10.0], [10.0, 20.0, 30.0]])
    assert k.label(1) == "(10, 20, 30)"


@pytest.mark.parametrize(
    "section, name, raw, message",
    [
        ("scenario", "onset", {"low": 0.5, "high": 0.1}, "scenario.onset: impossible range, low 0.5 > high 0.1"),
        ("scenario", "onset", {"start": 0.1, "num": 3}, "'scenario.onset.stop' is missing"),
        ("scenario", "encoder_noise", {"start": 0.0, "stop": 1.0, "num": 3, "log": True}, "a log grid needs start > 0 and stop > 0"),
        ("scenario", "onset", [], "scenario.onset grid list must not be empty"),
        ("scenario", "onset", "soon", "scenario.onset must be a number"),
        ("scenario", "onset", {"values": [0.1], "x": 1}, "unknown key 'scenario.onset.x'"),
        ("params", "k_r", {"low": 1.0, "high": 2.0}, "params are shared by every scenario of a chunk and cannot be random"),
        ("params", "hold", [2.5], "params.hold must be an integer number of samples"),
        ("scenario", "theta_start", [0.1, 2.0, 0.1], "scenario.theta_start: joint 2 angle 2 rad is outside its limits"),
        ("params", "k_r", -1.0, "params.k_r = -1 is outside its allowed range"),
    ],
)
def test_bad_factors_name_their_key(section, name, raw, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        factor(section, name, raw)


def test_the_tables_get_their_defaults_and_their_conflicts_checked():
    factors = parse_factors({"scenario": {"fault": [0, 1, 0]}, "params": {"threshold": {"values": [0.5, 0.7]}}}, ARM)
    assert list(factors)[:1] == ["scenario.fault"] and "params.threshold" in factors
    assert {"scenario.onset_fraction", "scenario.duration", "scenario.encoder_noise"} <= set(factors)  # defaults after the given ones
    with pytest.raises(ValueError, match="scenario.onset and scenario.onset_fraction both set the same thing"):
        parse_factors({"scenario": {"onset": 0.2, "onset_fraction": 0.5}}, ARM)
    with pytest.raises(ValueError, match="scenario.target_x and scenario.target_y must be given together"):
        parse_factors({"scenario": {"target_x": 1.0}}, ARM)
    with pytest.raises(ValueError, match="scenario.payload needs the coupled arm"):
        parse_factors({"scenario": {"payload": 1.0}}, ARM)
    with pytest.raises(ValueError, match="blocking_angle needs a fault with some k > 0"):
        parse_factors({"scenario": {"fault": [0, 0, 0], "blocking_angle": 0.3}}, ARM)
    with pytest.raises(ValueError, match=r"unknown key 'scenario.onsett'; allowed keys of \[scenario\]"):
        check_keys("scenario", {"onsett": 1}, {"onset"})
    np.testing.assert_array_equal(numbers("k", 2.0, 3), [2.0, 2.0, 2.0])
    with pytest.raises(ValueError, match=r"k must be a number or a list of 3 numbers, got shape \(2,\)"):
        numbers("k", [1.0, 2.0], 3)
