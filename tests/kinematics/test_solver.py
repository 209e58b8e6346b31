"""``jaxfdi.kinematics.solver.nearest_one``: one target to the element-wise 3-joint solver, or for
fewer joints to the enumeration, with the same answers as each."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi.kinematics.enumeration import nearest_enumerated
from jaxfdi.kinematics.geometry import tolerances


def args(lengths, lo, hi, blocked, theta0, target):
    tol, dtol = tolerances(jnp.float64)
    f = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
    return (f(lengths), f(lo), f(hi), jnp.asarray(blocked), f(theta0), f(target), 0.5 * (f(lo) + f(hi)), tol, dtol * float(np.sum(lengths)))


def test_three_joints_go_to_the_element_wise_solver(monkeypatch):
    # which solver answers, seen through stand-ins (nothing compiled): nearest_arm3's four
    # arrays come back as a NearestResult, the enumeration is not called
    from jaxfdi.kinematics import solver

    seen = []

    def arm3(*a):
        seen.append(a)
        return jnp.asarray([1.0, 2.0]), jnp.asarray([0.1, 0.4, 0.2]), jnp.asarray(0.5), jnp.asarray(False)

    def enumerated(*a):
        raise AssertionError("the enumeration answered for 3 joints")

    monkeypatch.setattr(solver, "nearest_arm3", arm3)
    monkeypatch.setattr(solver, "nearest_enumerated", enumerated)
    a = args([1.0, 0.8, 0.6], [0.0] * 3, [np.pi / 2] * 3, [False, True, False], [0.0, 0.4, 0.0], [1.2, 1.5])
    one = solver.nearest_one(*a)
    assert len(seen) == 1 and all(x is y for x, y in zip(seen[0], a))
    assert np.array_equal(np.asarray(one.point), [1.0, 2.0]) and float(one.distance) == 0.5 and not bool(one.reachable)


def test_fewer_joints_go_to_the_enumeration(monkeypatch):
    from jaxfdi.kinematics import solver

    def arm3(*a):
        raise AssertionError("nearest_arm3 answered for 2 joints")

    monkeypatch.setattr(solver, "nearest_arm3", arm3)
    a = args([1.0, 0.7], [0.0, -1.0], [np.pi / 2, 1.5], [False, False], [0.0, 0.0], [0.4, 1.3])
    one = jax.jit(solver.nearest_one, static_argnums=7)(*a)
    ref = jax.jit(nearest_enumerated, static_argnums=7)(*a)
    for name in ("point", "theta", "distance", "reachable"):
        np.testing.assert_array_equal(np.asarray(getattr(one, name)), np.asarray(getattr(ref, name)), err_msg=name)
    assert bool(one.reachable) and float(one.distance) < 1e-12
