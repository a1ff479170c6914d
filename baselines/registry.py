"""The method registry: every grasp generator (DGTR, baselines, the dataset's own
grasps) is a :class:`GraspMethod` registered under one or more names.

    @register("gt")
    class GroundTruth(GraspMethod): ...

    method = get_method("gt")

Entries may be lazy (``"module:object"`` strings) so heavy dependencies load only when a
method is used. An unknown name raises with close matches and the full list.
"""
from __future__ import annotations

import abc
import difflib
import importlib

from dgtr.grasp import GraspBatch

__all__ = ["GraspMethod", "register", "register_lazy", "get_method", "available_methods"]


class GraspMethod(abc.ABC):
    """A grasp generator. ``predict`` returns up to ``k`` grasps for one object."""

    name: str = "method"

    @abc.abstractmethod
    def predict(self, dataset, code: str, *, k: int | None, seed: int) -> GraspBatch:
        """Grasps for object ``code`` of ``dataset`` (a DexGraspNet-layout dataset),
        at that object's dataset scales. ``k=None``: the method's natural count."""


_REGISTRY: dict[str, type[GraspMethod] | str] = {}


def _add(name: str, entry) -> None:
    if name in _REGISTRY and _REGISTRY[name] != entry:
        raise ValueError(f"method name {name!r} is already registered to {_REGISTRY[name]!r}")
    _REGISTRY[name] = entry


def register(*names: str):
    """Class decorator: register a :class:`GraspMethod` subclass under ``names``."""
    if not names:
        raise ValueError("register: give at least one name")

    def deco(cls):
        if not (isinstance(cls, type) and issubclass(cls, GraspMethod)):
            raise TypeError(f"register: {cls!r} is not a GraspMethod subclass")
        for n in names:
            _add(n, cls)
        cls.name = names[0]
        return cls

    return deco


def register_lazy(name: str, target: str) -> None:
    """Register ``"module:Class"`` without importing it."""
    if ":" not in target:
        raise ValueError(f"register_lazy: target must be 'module:object', got {target!r}")
    _add(name, target)


def available_methods() -> list[str]:
    return sorted(_REGISTRY)


def get_method(name: str, **kwargs) -> GraspMethod:
    """Instantiate the method registered as ``name``."""
    entry = _REGISTRY.get(name)
    if entry is None:
        close = difflib.get_close_matches(name, _REGISTRY, n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown method {name!r}.{hint} Available: {', '.join(available_methods())}")
    if isinstance(entry, str):
        module, obj = entry.split(":")
        entry = getattr(importlib.import_module(module), obj)
        if not (isinstance(entry, type) and issubclass(entry, GraspMethod)):
            raise TypeError(f"method {name!r}: {module}:{obj} is not a GraspMethod subclass")
        _REGISTRY[name] = entry
    return entry(**kwargs)


register_lazy("gt", "baselines.ground_truth:GroundTruth")
