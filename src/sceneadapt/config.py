"""The typed configs' common base: one frozen-or-not dataclass per part (backbone, adapters, scene
encoder, diffusion, losses, optimiser, sampling), the same object end to end (docs/architecture.md,
"Configs"):

    recipe (jsonargparse builds the dataclass)  ->  module (takes it)  ->  checkpoint / adapter file
    (``to_dict()``, plain JSON-able values)  ->  ``Config.from_dict(saved)`` rebuilds the same object

:meth:`Config.coerce` is what a module calls on an argument that may arrive as the dataclass (a recipe,
Python), as a plain dict (a checkpoint's hyperparameters) or as None (the defaults).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, TypeVar

C = TypeVar("C", bound="Config")


@dataclass(frozen=True)
class Config:
    """Base of the config dataclasses: JSON round trip (unknown keys refused by name) and coercion.

    A config is a frozen dataclass (``@dataclass(frozen=True)`` on the subclass too): what a module was
    built with cannot drift from what it saves, and a default instance in a signature is safe to share.
    Being a dataclass all the way down is also what makes jsonargparse expose its fields in recipes
    (``model.init_args.sceneco.heads``) rather than ask for a ``class_path``."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls: type[C], d: dict[str, Any]) -> C:
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown fields {unknown} (known: {sorted(names)})")
        return cls(**d)

    @classmethod
    def coerce(cls: type[C], value: Any, where: str) -> C:
        """``value`` as a ``cls``: an instance is copied (so a shared default is never changed), a dict
        is read with :meth:`from_dict`, None gives the defaults; anything else raises
        :class:`~sceneadapt.errors.InputError` naming ``where``."""
        from sceneadapt.errors import InputError

        try:
            if value is None:
                return cls()
            if isinstance(value, cls):
                return dataclasses.replace(value)  # type: ignore[type-var]
            if isinstance(value, dict):
                return cls.from_dict(value)
        except (TypeError, ValueError) as e:
            raise InputError(where, str(e)) from None
        raise InputError(where, f"must be a {cls.__name__} or a mapping of its fields, got {type(value).__name__}")


def at_least(key: str, value: float | None, low: float) -> None:
    """A config's range check: ``value`` (None passes) must be a finite number >= ``low``; a ``ValueError``
    names ``key``."""
    if value is not None and not (math.isfinite(value) and value >= low):
        raise ValueError(f"{key} must be a finite number >= {low:g}, got {value!r}")


def plain(value: Any) -> Any:
    """Config dataclasses (at any depth of dicts/lists) as plain dicts: what checkpoints store."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return value.to_dict() if isinstance(value, Config) else dataclasses.asdict(value)
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(plain(v) for v in value)
    return value
