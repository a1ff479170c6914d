"""Inference on Ray actors: ``bench run --executor ray --inference ray [--inference-gpus G]``.

By default a method runs in the driver (the ``bench run`` process), on whatever device
its ``device`` option names. With ``--inference ray`` each learned method is built inside
a Ray actor of its own that asks the cluster for ``G`` GPUs (default 1; fractions share
a GPU, ``0`` puts the actor on a CPU) and reserves no CPU (like the driver's own
inference, it shares the machine with the physics; a reserved CPU could leave a small
local instance no slot for the physics and the run waiting forever); the driver sends it each batch's
observations and gets the grasps back, on the CPU. Give the method its device as usual
(``--method-arg dgtr.device=cuda``): Ray sets ``CUDA_VISIBLE_DEVICES`` for the actor, so
``cuda`` is the GPU it was given.

    method = RemoteMethod(ray, "dgtr", {"device": "cuda"}, gpus=1)   # builds it in the actor
    grasps = method.predict(observations, seed=0)                    # list[GraspBatch], CPU
    ms = method.timed_predict(observations[:1], seed=0)              # timed in the actor

What stays the same: the method's options, its ``describe()`` (so the run's identity and
its resume do not depend on where inference ran, as long as the actor's node has the
package and its checkpoints at the driver's paths: the description names the checkpoint
path), its grasps for the same device, and
``t_inf_ms``, which is timed inside the actor around the ``predict`` call alone (the
observations' and grasps' transfer is not counted). Methods that read the evaluated
dataset (``needs_dataset``: ``gt``) or a file of predictions (``file:``) have nothing to
infer and stay in the driver. Where inference ran goes into ``manifest.json``
(``inference``: per method label, ``driver`` or the actor's node and GPU ids).

Errors raised while building or running the method in the actor come back as the same
:mod:`dgtr.errors` class (so the same exit code), with the method's own message.
"""
from __future__ import annotations

import contextlib
from typing import Any, Sequence

from dgtr.learning.method import GraspMethod, MethodError, Observation
from dgtr.errors import BenchError
from dgtr.grasp import GraspBatch

__all__ = ["RemoteMethod", "runs_remotely"]


def runs_remotely(spec: str) -> bool:
    """Whether ``--inference ray`` moves ``spec`` to an actor (not ``gt`` or ``file:``)."""
    from dgtr.learning.registry import FILE_PREFIX, get_method_class

    return not spec.startswith(FILE_PREFIX) and not get_method_class(spec).needs_dataset


def _wrap_error(e: BaseException) -> tuple[str, str, str]:
    return (type(e).__module__, type(e).__qualname__, str(e))


class _MethodActor:
    """The actor's body: one built method. Every call returns ``("ok", value)`` or
    ``("error", (module, class, message))`` so that the driver re-raises the method's
    own error class rather than Ray's wrapper."""

    def __init__(self, spec: str, options: dict) -> None:
        from dgtr.learning.registry import build_method

        try:
            self.method, self.error = build_method(spec, options), None
        except BenchError as e:
            self.method, self.error = None, _wrap_error(e)

    def _call(self, fn, *args, **kw):
        if self.error is not None:
            return "error", self.error
        try:
            return "ok", fn(*args, **kw)
        except BenchError as e:
            return "error", _wrap_error(e)

    def info(self):
        import ray

        def body():
            ctx = ray.get_runtime_context()
            return dict(name=self.method.name, options=self.method.options, describe=self.method.describe(),
                        node=ctx.get_node_id(), gpu_ids=[str(g) for g in ray.get_gpu_ids()])
        return self._call(body)

    def predict(self, observations, seed):
        return self._call(lambda: [g.to(device="cpu") for g in self.method.predict(observations, seed=seed)])

    def timed_predict(self, observations, seed):
        return self._call(self.method.timed_predict, observations, seed=seed)

    def run_notes(self, codes):
        return self._call(self.method.run_notes, codes)


def _unwrap(reply) -> Any:
    status, value = reply
    if status == "ok":
        return value
    module, qualname, message = value
    import importlib

    try:
        cls = importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
        if not (isinstance(cls, type) and issubclass(cls, BenchError)):
            raise TypeError
    except (ImportError, AttributeError, TypeError):
        cls = MethodError
    raise cls(message)


class RemoteMethod(GraspMethod):
    """A :class:`GraspMethod` built and run in a Ray actor (see the module doc).

    Args:
        ray: the imported ``ray`` module, already initialised (``ray.init``).
        spec, options: as for :func:`dgtr.learning.registry.build_method` (no dataset).
        gpus: GPUs the actor asks for (``0``: a CPU actor; fractions share a GPU).
    """

    def __init__(self, ray, spec: str, options: dict | None = None, *, gpus: float = 1.0) -> None:
        if isinstance(gpus, bool) or not isinstance(gpus, (int, float)) or not gpus >= 0:
            raise MethodError(f"inference gpus: expected a number >= 0, got {gpus!r}")
        self._ray, self.gpus = ray, float(gpus)
        actor_cls = ray.remote(_MethodActor).options(num_cpus=0, num_gpus=self.gpus)
        self._actor = actor_cls.remote(spec, dict(options or {}))
        info = self._get(self._actor.info.remote())
        self.name, self.options, self._describe = info["name"], info["options"], info["describe"]
        self.location = dict(where="ray", gpus=self.gpus, node=info["node"], gpu_ids=info["gpu_ids"])

    def _get(self, ref):
        return _unwrap(self._ray.get(ref))

    def predict(self, observations: Sequence[Observation], *, seed: int) -> list[GraspBatch]:
        return self._get(self._actor.predict.remote(list(observations), seed))

    def timed_predict(self, observations: Sequence[Observation], *, seed: int) -> float:
        return float(self._get(self._actor.timed_predict.remote(list(observations), seed)))

    def uncached(self) -> contextlib.AbstractContextManager:
        raise MethodError("RemoteMethod: time it with timed_predict (the actor runs predict inside uncached)")

    def run_notes(self, codes: Sequence[str]) -> list[str]:
        return self._get(self._actor.run_notes.remote(list(codes)))

    def n_parameters(self) -> int | None:
        return self._describe.get("n_parameters")

    def describe(self) -> dict[str, Any]:
        return dict(self._describe)

    def close(self) -> None:
        """End the actor (its GPU goes back to the cluster)."""
        if self._actor is not None:
            self._ray.kill(self._actor)
            self._actor = None
