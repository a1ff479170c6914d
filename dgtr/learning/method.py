"""The method interface: what the harness gives a grasp generator, and what it returns.

The harness (``bench run``) prepares one :class:`Observation` per (object, scale) -- the
same point cloud for every method -- and hands a method a list of them at once; the
method returns one :class:`~dgtr.grasp.GraspBatch` per observation, in order::

    class MyMethod(GraspMethod):
        def __init__(self, *, checkpoint: str, device: str = "cpu", n_grasps: int = 16):
            config, state = load_checkpoint(checkpoint)     # dgtr.learning.checkpoint
            ...
        def predict(self, observations, *, seed):
            return [self.sample(o.points, o.scale, seed) for o in observations]

Options are the constructor's keyword arguments, given on the command line as
``--method-arg LABEL.KEY=VALUE`` (see :mod:`dgtr.learning.registry`). Conventional names,
so that every method reads the same: ``checkpoint`` (a path in the
:mod:`dgtr.learning.checkpoint` format), ``device`` (``cpu``, ``cuda``, ``cuda:1``),
``n_grasps`` (grasps per observation), ``tta`` (test-time adaptation on/off).

A method that needs the evaluated dataset itself (only ``gt``: the dataset's own
grasps) sets ``needs_dataset = True`` and takes it as the ``dataset`` keyword; no other
method sees the dataset. Training is not part of this interface: a learned method
subclasses :class:`~dgtr.learning.adapter.LearnedMethod` with a training recipe, and
``bench train <method>`` runs that recipe through the one trainer
(:mod:`dgtr.learning.trainer`), which writes the checkpoint the method loads.
"""
from __future__ import annotations

import abc
import contextlib
import dataclasses
from pathlib import Path
from typing import Any, Sequence

import torch

from dgtr.errors import DataError, UsageError
from dgtr.grasp import GraspBatch

__all__ = ["Observation", "GraspMethod", "MethodError", "MethodUsageError", "ENTRY_POINT_GROUP",
           "installed_methods", "name_of", "prefixed_options", "typed"]


class MethodError(DataError):
    """A method that cannot be found, built or run as configured."""


class MethodUsageError(UsageError, MethodError):
    """A method spec or option that is unknown or malformed (exit code 2)."""


def prefixed_options(fields: dict, config_cls: type, *, method: str, others: str, prefix: str = "tta_"):
    """``{"<prefix><field>": value}`` -> ``config_cls(field=value, ...)``, a dataclass of a
    method's settings (e.g. its test-time adaptation's) given as method options; an unknown
    option (``others``: the method's other options, for the message) or a bad value raises
    :class:`MethodError` naming it."""
    known = {f"{prefix}{f.name}": f for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(fields) - set(known))
    if unknown:
        raise MethodError(f"{method}: unknown option(s) {unknown}; the options are {others} and "
                          f"{', '.join(sorted(known))}")
    values = {known[k].name: typed(v, known[k].type if isinstance(known[k].type, str) else
                                   getattr(known[k].type, "__name__", ""), where=f"{method}: {k}")
              for k, v in fields.items()}
    try:
        return config_cls(**values)
    except (TypeError, ValueError) as e:
        raise MethodError(f"{method}: {e}") from None


def typed(value, type_name: str, *, where: str):
    """``value`` checked against a settings field's declared scalar type (``bool``, ``int``,
    ``float``, ``str``; an int is taken for a float); other types pass unchecked. A
    mismatch raises :class:`MethodError`: a string ``"false"`` must not switch a bool on."""
    if type_name == "bool":
        ok = isinstance(value, bool)
    elif type_name == "int":
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif type_name == "float":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif type_name == "str":
        ok = isinstance(value, str)
    else:
        return value
    if not ok:
        raise MethodError(f"{where}: expected {'an' if type_name == 'int' else 'a'} {type_name}, got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class Observation:
    """What a method sees of one object at one scale.

    Attributes:
        code: the object's code (for logging; a method must not look the object up).
        scale: the object's scale; the grasps it returns must carry it.
        points: ``(P, 3)`` float32, the complete object point cloud in the object frame
            at ``scale``, metres (farthest-point samples of the surface, ``P = 4,096`` by
            default; the same points for every method of a run). Empty, ``(0, 3)``, when
            no method of the run reads points (all have ``uses_points = False``).
        normals: ``(P, 3)`` float32 outward unit normals at ``points``.
    """

    code: str
    scale: float
    points: torch.Tensor
    normals: torch.Tensor


class _RegisteredName:
    """A method class's ``name``: the name it is registered under (looked up until the
    registry or ``@register`` sets it on the class; an instance may set its own)."""

    def __get__(self, obj, cls) -> str:
        return name_of(cls)


#: the entry-point group of installed methods (:mod:`dgtr.learning.registry`)
ENTRY_POINT_GROUP = "dgtr_bench.methods"


def installed_methods() -> dict[str, list[tuple[str, str]]]:
    """name -> the distinct ``(module:Class, package)`` targets installed under it (more
    than one: two packages collide on the name)."""
    import importlib.metadata as md

    out: dict[str, list[tuple[str, str]]] = {}
    for ep in md.entry_points(group=ENTRY_POINT_GROUP):
        targets = out.setdefault(ep.name, [])
        if all(ep.value != value for value, _ in targets):
            targets.append((ep.value, ep.dist.name if ep.dist is not None else "?"))
    return out


def name_of(cls: type) -> str:
    """The first installed method name (in sorted order) that points at ``cls``, else
    ``"method"`` (a class registered in-process has its name set)."""
    target = f"{cls.__module__}:{cls.__qualname__}"
    for name, targets in sorted(installed_methods().items()):
        if any(value == target for value, _ in targets):
            return name
    return "method"


class GraspMethod(abc.ABC):
    """A grasp generator (see the module doc). Subclasses implement :meth:`predict`."""

    #: the name it is registered under (:mod:`dgtr.learning.registry`; ``"method"`` if none)
    name = _RegisteredName()
    #: the constructor takes ``dataset=`` (the evaluated :class:`DexGraspNetDataset`)
    needs_dataset: bool = False
    #: ``predict`` reads the observations' ``points`` / ``normals``. A method that needs only
    #: each observation's code and scale (``gt``, ``file:``) sets it False; a run of only
    #: such methods then skips sampling the clouds (a farthest-point sampling per object in
    #: the driver, serial however large the cluster).
    uses_points: bool = True
    #: the options it was built with (set by :func:`dgtr.learning.registry.build_method`)
    options: dict[str, Any] = {}

    @classmethod
    def check_options(cls, options: dict[str, Any]) -> None:
        """Refuse bad ``options`` (:class:`MethodError`) without building the method: no
        checkpoint is read (``bench experiment`` checks every row before it trains). The
        registry has already checked the names and the annotated scalar types of the
        constructor's own parameters; a method taking ``**fields`` checks those here."""

    @abc.abstractmethod
    def predict(self, observations: Sequence[Observation], *, seed: int) -> list[GraspBatch]:
        """One :class:`GraspBatch` per observation, in order; each grasp's ``scale`` is
        its observation's. An empty batch is allowed (it scores as an object with no
        grasps). ``seed`` seeds any sampling: the same seed gives the same grasps."""

    def uncached(self) -> contextlib.AbstractContextManager:
        """A context in which :meth:`predict` reuses no memoised result (the harness times
        batch-1 inference inside it: ``t_inf_ms``). A method that caches overrides it;
        default: nothing to switch off."""
        return contextlib.nullcontext()

    def timed_predict(self, observations: Sequence[Observation], *, seed: int) -> float:
        """Milliseconds of one :meth:`predict` call inside :meth:`uncached`, its output
        discarded (the harness's batch-1 ``t_inf_ms``). A method that runs elsewhere (a
        Ray actor: :class:`bench.remote.RemoteMethod`) overrides it to time the call
        where it runs, without the transfer."""
        import time

        with self.uncached():
            t0 = time.perf_counter()
            self.predict(observations, seed=seed)
            return 1000 * (time.perf_counter() - t0)

    def run_notes(self, codes: Sequence[str]) -> list[str]:
        """One-line notes for the end of a run over ``codes`` (e.g. inputs it was given
        that no observation used). Default: none."""
        return []

    def n_parameters(self) -> int | None:
        """Number of learned parameters (``None``: not a learned method). Default:
        counted from a ``model`` attribute that is a ``torch.nn.Module``."""
        model = getattr(self, "model", None)
        if isinstance(model, torch.nn.Module):
            return sum(p.numel() for p in model.parameters())
        return None

    def describe(self) -> dict[str, Any]:
        """JSON-ready description for ``manifest.json``: name, class, options, checkpoint
        (a ``checkpoint`` attribute, else the option) and its digest (a
        ``checkpoint_sha256`` attribute, else hashed here), parameter count."""
        from dgtr.learning.checkpoint import checkpoint_digest

        ckpt = getattr(self, "checkpoint", None) or self.options.get("checkpoint")
        digest = getattr(self, "checkpoint_sha256", None)  # a learned method hashes its checkpoint once, on load
        return dict(name=self.name, cls=f"{type(self).__module__}:{type(self).__qualname__}",
                    options={k: (str(v) if isinstance(v, Path) else v) for k, v in self.options.items()},
                    checkpoint=None if ckpt is None else str(ckpt),
                    checkpoint_sha256=digest if digest is not None or ckpt is None else checkpoint_digest(ckpt),
                    n_parameters=self.n_parameters())
