"""The arm, its limits, the lock patterns and the plain-numpy forward kinematics shared by the
kinematics tests."""

import numpy as np

from jaxfdi import Arm, Lock

ARM = Arm()
L = np.asarray(ARM.lengths)
LO = np.asarray(ARM.lower)
HI = np.asarray(ARM.upper)
N = 12  # one batch size for most calls: each new shape is a fresh compile
MASKS = [np.array([(code >> i) & 1 for i in range(3)], bool) for code in range(8)]


def fk_np(theta):
    phi = np.cumsum(theta, axis=-1)
    return np.stack([np.sum(L * np.cos(phi), -1), np.sum(L * np.sin(phi), -1)], -1)


def random_lock(rng, mask):
    return Lock(mask, np.where(mask, rng.uniform(LO, HI), 0.0))
