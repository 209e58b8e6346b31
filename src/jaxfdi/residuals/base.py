"""The residual-generator protocol: what every ``SimParams.generator`` provides.

A residual generator is a frozen pytree dataclass (``jax.tree_util.register_dataclass``) that
subclasses ``ResidualGenerator``: its fields are its numbers (arrays, so changing one never
recompiles), its type is part of the pytree structure (each generator compiles its own
program), and its class attributes say how the simulator, the tuner, the params files and the
sweeps treat it. ``jaxfdi.residuals.registry`` maps names to the classes; adding a generator
is writing one module with such a class and registering it (``docs/architecture.md``, "Adding
a residual generator").

Per sample ``n`` of one scenario the simulator calls ``update(fdi, consts, state, y_n, u_n,
dt, layout)``, which returns the next state and the residual ``r_n (J,)`` the detector, the diagnosis
and the supervisor act on. Everything is unbatched: ``vmap`` (or the lane layout of
``jaxfdi.sim.lanes``) batches at the edge.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import numpy as np

from jaxfdi.core.observer import ObserverGains
from jaxfdi.fusion import DIRECT, Layout
from jaxfdi.plants import PlantModel, is_servo


class ResidualGenerator:
    """Base class of the residual generators.

    Class attributes (set by each subclass):
      name: the registry name (``default_params(generator=name)``, params files, sweeps, CLI).
      description: one line for tables and the command line's help.
      offset_estimate: the residual estimates an input offset in V (the paper's ``x_c1`` and
        its peers): a blocked joint reads ``-u``, so eq. 9's ``k_hat = -r u / u^2`` applies and
        the adaptive threshold ``a |u|`` keeps its meaning.
      threshold: default alarm levels ``h`` for 3 joints, in the residual's unit, calibrated
        for 2.5e-4 false alarms per noisy fault-free run (``tuning.calibrate_thresholds``;
        ``experiments/residual_comparison.py`` reproduces them).
      effort_gain: default adaptive-threshold gains ``a`` for 3 joints (0 where the residual
        is not in volts).
      trainable: the tuner's default parameters, name -> transform to an unconstrained number
        (``"log"``: positive; ``"logit"``: in (0, 1); ``"logit_dt"``: ``x dt`` in (0, 1)). A name
        is a field of the generator or a ``SimParams`` number (``k_r``, ``k_i``,
        ``effort_gain``, ...).
      observer_loop: the residual is the paper's corrective loop, whose gains the tuner keeps
        under the loop's spectral-radius bound.
      has_margin: the generator bounds its healthy residual along the motion (``margin``): a
        state-dependent part of the threshold.
      scalars: the fields that are scalars (); every other field is per joint (J,).
      default_model: the nominal model ``default_params(generator=name)`` gives it
        (``"servo"`` or ``"rigid"``).
    """

    name: ClassVar[str]
    description: ClassVar[str] = ""
    offset_estimate: ClassVar[bool] = False
    threshold: ClassVar[tuple] = ()
    effort_gain: ClassVar[tuple] = (0.0, 0.0, 0.0)
    trainable: ClassVar[dict] = {}
    observer_loop: ClassVar[bool] = False
    has_margin: ClassVar[bool] = False
    scalars: ClassVar[tuple] = ()
    default_model: ClassVar[str] = "servo"

    @classmethod
    def default(cls, n_joints: int, encoder_noise: float = 2e-4) -> ResidualGenerator:
        """The default settings for ``n_joints`` joints and encoders of noise ``encoder_noise`` rad."""
        raise NotImplementedError

    def check(self, model: PlantModel, n_joints: int, dt, all_encoders: bool) -> None:
        """Checks concrete settings against the FDI model and outputs (``ValueError`` naming
        the field): per-joint fields of shape (J,), scalars of shape (). Subclasses add their
        ranges and the models they can use."""
        for f in dataclasses.fields(self):
            shape = () if f.name in self.scalars else (n_joints,)
            got = np.shape(getattr(self, f.name))
            if got != shape:
                what = "a scalar" if shape == () else f"shape ({n_joints},) (one per joint)"
                raise ValueError(f"params.generator.{f.name} must be {what}, got shape {got}")

    def needs_every_encoder(self, all_encoders: bool) -> None:
        """Refuses output sets without every encoder (only the paper's observer has a model
        angle to put in place of a missing one)."""
        if not all_encoders:
            raise ValueError(
                f"generator {self.name!r} needs every encoder among the outputs (only the paper's observer has a model angle for a joint it does not measure)"
            )

    def needs_servo2(self, model: PlantModel) -> None:
        """Refuses a nominal model other than the order-2 servos (the filters and the parity
        relation are written for it)."""
        if not is_servo(model, 2):
            raise ValueError(
                f"generator {self.name!r} needs the nominal servo model of order 2 (default_params(model='servo')); the momentum observer also takes the rigid model"
            )

    def consts(self, model: PlantModel, model_consts, dt) -> Any:
        """What ``update`` needs of the FDI model, computed once per rollout outside the scan
        (default: the model's step constants, ``jaxfdi.plants.step_consts``)."""
        return model_consts

    def init(self, model: PlantModel, consts, theta0: jax.Array) -> Any:
        """The generator's state at rest at ``theta0 (J,)`` rad."""
        raise NotImplementedError

    def update(self, fdi: ObserverGains, consts, state, y: jax.Array, u: jax.Array, dt, layout: Layout = DIRECT) -> tuple[Any, jax.Array]:
        """One sample: ``(state_next, r_n (J,))`` from the FDI structure's angles ``y_n (J,)``
        rad and the command ``u_n (J,)`` V. ``fdi`` holds the nominal model (``fdi.model``) and
        the paper's observer gains; ``dt`` is the sample time in s; ``layout`` the program's
        static ``jaxfdi.fusion.Layout`` (for a model stepped by the coupled arm's integrator)."""
        raise NotImplementedError

    def angle(self, state) -> jax.Array:
        """The generator's joint angles ``(J,)`` rad before the sample's update (its model's
        or its estimate; the last reading where it has none)."""
        raise NotImplementedError

    def margin(self, fdi: ObserverGains, consts, state) -> jax.Array:
        """With ``has_margin``: the state-dependent part of the threshold after the sample's
        update, (J,) in the residual's unit; the detector's statistic is ``|r| - a e - margin``."""
        raise NotImplementedError

    def elementwise(self, model: PlantModel) -> bool:
        """Whether ``update`` is element-wise over joints and scenarios with this model, so the
        simulator runs it on the lanes directly (``jaxfdi.sim.lanes``) instead of per scenario."""
        return False
