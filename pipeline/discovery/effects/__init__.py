"""The effects discovery can name: the built-in library and the lab's own.

The registry holds one :class:`~pipeline.discovery.effects.base.Effect` per name,
the built-ins first in the order discovery tries them, then every effect an
installed package registers in the ``ergorig.effects`` entry-point group (an
``Effect`` subclass or instance; docs/discovery.md, "Adding an effect").  The
passes ask the registry what an effect is (:func:`get`, :func:`with_role`), never
for one by name.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points

from contract.errors import ConfigError
from pipeline.discovery.effects.backlash import Backlash
from pipeline.discovery.effects.base import Effect, Param, fmt
from pipeline.discovery.effects.compliance import Compliance
from pipeline.discovery.effects.delay import Delay
from pipeline.discovery.effects.freewheel import Freewheel
from pipeline.discovery.effects.gain import Gain
from pipeline.discovery.effects.inertia import Inertia
from pipeline.discovery.effects.lowpass import Lowpass
from pipeline.discovery.effects.periodic_load import PeriodicLoad
from pipeline.discovery.effects.resistance import SpeedResistance

__all__ = ["ENTRY_POINTS", "Effect", "Param", "any_role", "fmt", "get", "names",
           "register", "with_role"]

#: The entry-point group a package registers its effects in.
ENTRY_POINTS = "ergorig.effects"

BUILT_IN: tuple[type[Effect], ...] = (Compliance, Freewheel, SpeedResistance, Inertia, Delay,
                                      Gain, Lowpass, PeriodicLoad, Backlash)

_REGISTRY: dict[str, Effect] = {}


def register(effect: Effect | type[Effect], source: str = "") -> Effect:
    """Add ``effect`` to the registry (an instance, or a class made into one)."""
    e = effect() if isinstance(effect, type) and issubclass(effect, Effect) else effect
    if not isinstance(e, Effect) or not getattr(e, "name", ""):
        raise ConfigError(f"{source or effect!r}: an effect must be a "
                          "pipeline.discovery.effects.Effect with a name")
    if e.name in _REGISTRY:
        raise ConfigError(f"{source or e.name}: effect {e.name!r} is already registered "
                          f"({_REGISTRY[e.name]!r})")
    try:
        own = {p.name for p in e.params(_ANY_NOMINAL)}
    except Exception as exc:  # its parameters are what the engine fits: name the fault
        raise ConfigError(f"{source or e.name}: effect {e.name!r} gives no parameters: "
                          f"{type(exc).__name__} {exc}") from exc
    # A parameter is one value of the model: two effects with one name would share it.
    taken = {p.name: n for n, x in _REGISTRY.items() for p in x.params(_ANY_NOMINAL)}
    clash = sorted((own & set(taken)) | (own & {"T0"}))
    if clash:
        raise ConfigError(f"{source or e.name}: effect {e.name!r} parameter(s) "
                          f"{', '.join(clash)} already used by "
                          f"{', '.join(sorted({taken.get(c, 'the resistance level') for c in clash}))}")
    _REGISTRY[e.name] = e
    return e


#: A nominal drive to list an effect's parameters with (their names do not depend on it).
_ANY_NOMINAL = {"I_Eff": 1.0, "I_Crk": 0.05, "T_Eff": 10.0, "K_Eff": float("inf"),
                "C_Eff": 0.0}


def _load() -> None:
    for cls in BUILT_IN:
        register(cls)
    for ep in sorted(entry_points(group=ENTRY_POINTS), key=lambda ep: ep.name):
        where = f"entry point {ep.name} = {ep.value} ({ENTRY_POINTS})"
        try:
            obj = ep.load()
        except Exception as exc:  # a broken plugin is named, never half-loaded
            raise ConfigError(f"{where}: cannot load: {exc}") from exc
        register(obj, where)


def get(name: str) -> Effect:
    """The effect called ``name``."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(name) from None


def names() -> tuple[str, ...]:
    """Every effect's name, in the order discovery tries them."""
    return tuple(_REGISTRY)


def with_role(test: Callable[[Effect], object], among: tuple[str, ...] | None = None
              ) -> tuple[str, ...]:
    """The names (of ``among``, else of all, in their order) of the effects ``test``
    holds for, e.g. ``with_role(lambda e: e.spring, spec.effects)``."""
    return tuple(n for n in (names() if among is None else among) if test(get(n)))


def any_role(effects: tuple[str, ...], test: Callable[[Effect], object]) -> bool:
    """Whether any of ``effects`` is of the kind ``test`` asks, e.g.
    ``any_role(spec.effects, lambda e: e.spring)``."""
    return any(test(get(n)) for n in effects)


_load()
