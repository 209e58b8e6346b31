"""The registry of residual generators: names -> classes (``jaxfdi.residuals.base``).

Everything that names a generator (``default_params(generator=...)``, params files, sweeps,
the tuner, ``jaxfdi compare`` and ``jaxfdi tune``) looks it up here; nothing else dispatches on
generator names. The built-in generators are listed below; ``register`` adds another (a class
that follows the protocol), for the process that calls it.
"""

from __future__ import annotations

from jaxfdi.residuals.base import ResidualGenerator
from jaxfdi.residuals.imm import ImmSettings
from jaxfdi.residuals.kalman import KalmanSettings
from jaxfdi.residuals.momentum import MomentumSettings
from jaxfdi.residuals.observer import ObserverSettings
from jaxfdi.residuals.parity import ParitySettings
from jaxfdi.residuals.torque import TorqueSettings

BUILTIN = (ObserverSettings, MomentumSettings, KalmanSettings, ImmSettings, ParitySettings, TorqueSettings)

_REGISTRY: dict[str, type[ResidualGenerator]] = {cls.name: cls for cls in BUILTIN}


def register(cls: type[ResidualGenerator]) -> type[ResidualGenerator]:
    """Adds the generator class ``cls`` under ``cls.name`` (usable as a decorator). A
    built-in name cannot be taken; registering the same class again is a no-op."""
    if not (isinstance(cls, type) and issubclass(cls, ResidualGenerator)):
        raise ValueError(f"a residual generator must subclass jaxfdi.residuals.ResidualGenerator, got {cls!r}")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"{cls.__name__}.name must be an identifier, got {name!r}")
    if _REGISTRY.get(name, cls) is not cls:
        raise ValueError(f"generator name {name!r} is taken by {_REGISTRY[name].__name__}")
    if len(cls.threshold) == 0:
        raise ValueError(f"{cls.__name__}.threshold must give the default alarm levels (one per joint, for 3 joints)")
    _REGISTRY[name] = cls
    return cls


def unregister(name: str) -> None:
    """Removes a generator added by ``register`` (the built-ins stay)."""
    if name in {c.name for c in BUILTIN}:
        raise ValueError(f"the built-in generator {name!r} cannot be removed")
    _REGISTRY.pop(name, None)


def generator_names() -> tuple[str, ...]:
    """The registered generator names, built-ins first."""
    return tuple(_REGISTRY)


def generator_class(name) -> type[ResidualGenerator]:
    """The class registered as ``name`` (``ValueError`` listing the known names otherwise)."""
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f"generator: unknown residual generator {name!r}; known: {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def check_generator_name(name) -> str:
    """A registered generator name (``ValueError`` listing them otherwise)."""
    return generator_class(name).name


def generator_of(settings) -> ResidualGenerator:
    """``settings`` as a registered generator (``ValueError`` naming the type otherwise)."""
    if isinstance(settings, ResidualGenerator) and _REGISTRY.get(getattr(type(settings), "name", None)) is type(settings):
        return settings
    raise ValueError(
        f"params.generator must be a registered residual generator ({', '.join(c.__name__ for c in _REGISTRY.values())}), got {type(settings).__name__}"
    )


def generator_name(settings) -> str:
    """The registry name of a ``SimParams.generator`` value."""
    return generator_of(settings).name


def default_generator(name: str, n_joints: int, encoder_noise: float = 2e-4) -> ResidualGenerator:
    """The default settings of generator ``name`` for ``n_joints`` joints."""
    return generator_class(name).default(n_joints, encoder_noise)


def detector_defaults(name: str) -> dict:
    """The detector's defaults of generator ``name`` for 3 joints: ``threshold`` (the residual's
    unit) and ``effort_gain`` (V per V of command)."""
    cls = generator_class(name)
    return dict(threshold=tuple(cls.threshold), effort_gain=tuple(cls.effort_gain))
