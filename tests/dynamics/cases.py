"""Random coupled arms shared by the dynamics tests."""

from jaxfdi.dynamics import RigidArm, rigid_arm


def random_arm(rng, n=3) -> RigidArm:
    """An arm with random (valid) link parameters, friction and motors."""
    lengths = rng.uniform(0.3, 1.2, n)
    return rigid_arm(
        lengths=lengths,
        masses=rng.uniform(0.5, 4.0, n),
        com=lengths * rng.uniform(0.0, 1.0, n),
        inertia=rng.uniform(0.01, 0.5, n),
        armature=rng.uniform(0.0, 0.3, n),
        gravity=rng.uniform(0.0, 10.0),
        viscous=rng.uniform(0.0, 0.5, n),
        coulomb=rng.uniform(0.0, 0.5, n),
        coulomb_width=rng.uniform(0.01, 0.1, n),
        gear=rng.uniform(50.0, 150.0, n),
        torque_constant=rng.uniform(0.005, 0.05, n),
        resistance=rng.uniform(0.01, 1.0, n),
        back_emf=rng.uniform(0.005, 0.05, n),
    )
