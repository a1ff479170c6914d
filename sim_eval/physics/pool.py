"""A process pool for the judge: workers prepare, simulate and score; the parent only sends.

    with HoldTestPool(workers=2) as pool:
        result = pool.run(obj, grasps, protocol="dexgraspnet")          # one object
        result = pool.run(obj, grasps, protocol="dexgraspnet", q1=True)  # and its Q1 (result.q1)
        result = pool.run(obj, grasps, margin=True)      # and the stability margin (result.margin_g)
        results = list(pool.run_many(objects, protocol="dexgraspnet"))  # objects overlap
        handle = pool.submit(obj, grasps); ...; result = pool.collect(handle)

Each task is one chunk of one object's grasps, and a worker does the whole judge on it
(:func:`~sim_eval.physics.hold.six_direction_test`: input checks, penetration gate and
hand depth, squeeze targets, the simulation; then Q1 when asked), so nothing serial is
left in the parent but pickling and the object's penetration points (one farthest-point
sampling, ~0.6 s, made before pickling so that no worker repeats it): the object goes
out as bytes pickled once per object, and a worker unpickles it once and keeps it (and
its compiled scenes) in a small cache of recent objects.
A chunk is ``max(chunk, ceil(B / workers))`` grasps, so one object's grasps are split only
as far as the workers need (every worker that gets part of an object pays that object's
own costs: unpickling, scene compilation). :meth:`submit` returns at
once; submitting several objects before collecting them (:meth:`run_many`, ``bench run``)
keeps every worker busy across objects. Results equal :func:`six_direction_test`'s, and
``q1`` equals :func:`sim_eval.metrics.q1.q1` on the valid grasps with the gate's
penetration (0 for invalid ones).

Workers are started with ``spawn`` (no torch state forked into them), run torch on one
thread, and keep their caches for their lifetime. A worker that raises propagates its
exception (one bad grasp never raises -- see ``simulate.py`` -- so an exception here is
a real bug). Workers ignore Ctrl-C and exit when the parent dies
(:func:`dgtr.workers.guard_worker`): without that a ``kill -9`` of the parent left each
worker (about 370 MB) and the resource tracker alive for ever.

:class:`RayHoldTestPool` is the same pool with Ray tasks instead of local processes
(``bench run --executor ray``): each object's bytes are put in Ray's object store once,
its penetration points are sampled by one Ray task (not in the driver), each chunk becomes a Ray task running the same :func:`_work` in a Ray worker (which keeps
its own caches for its lifetime), and the answers are collected the same way, so the
results are the same arrays.
"""
from __future__ import annotations

import collections
import concurrent.futures as cf
import dataclasses
import math
import multiprocessing as mp
import os
import pickle
import time
from typing import Iterable, Iterator

import numpy as np
import torch

from dgtr.grasp import GraspBatch
from dgtr.hand.penetration import penetration_points
from dgtr.workers import guard_worker
from sim_eval.physics.hold import (HoldResult, JudgeHands, SceneCache, object_key, resolve_margin, resolve_protocol,
                                   six_direction_test)
from sim_eval.physics.margin import MarginSearch
from sim_eval.physics.protocol import Protocol

__all__ = ["HoldTestPool", "RayHoldTestPool", "PoolHandle"]

#: objects a worker keeps (each with its scenes; a few MB each)
_KEEP_OBJECTS = 4
#: prepared objects a Ray pool keeps referenced in the object store (a bench run batch
#: is 8 objects by default; every method of the batch reuses them)
_KEEP_PREPARED = 64


class _WorkerState:
    """One worker process's caches (never shared; the parent never touches them)."""

    def __init__(self) -> None:
        self.objects: collections.OrderedDict[str, object] = collections.OrderedDict()
        self.scenes = SceneCache()
        self.hands = JudgeHands()
        self.q1_hand = None

    def object(self, key: str, payload: bytes):
        obj = self.objects.pop(key, None)
        if obj is None:
            obj = pickle.loads(payload)
            if len(self.objects) >= _KEEP_OBJECTS:  # forget the oldest object and its scenes
                old, _ = self.objects.popitem(last=False)
                self.scenes.forget(old)
        self.objects[key] = obj
        return obj


_STATE: _WorkerState | None = None


def _init_worker(parent_pid: int | None) -> None:
    global _STATE
    if parent_pid is not None:  # a local pool's worker; Ray manages its own workers' lives
        guard_worker(parent_pid)
    # MuJoCo prints each warning and appends it to MUJOCO_LOG.TXT in the working folder; the
    # judge reads the warning counters instead (a warning fails the grasp as "unstable")
    import mujoco

    mujoco.set_mju_user_warning(lambda msg: None)
    torch.set_num_threads(1)
    _STATE = _WorkerState()


def _work(key: str, payload: bytes, protocol: dict, grasps: dict, index: np.ndarray, reference: bool,
          with_q1: bool, margin: MarginSearch | None = None) -> tuple[np.ndarray, dict]:
    """The judge on one chunk: ``grasps`` as numpy arrays (:meth:`GraspBatch` fields);
    returns ``(index, {HoldResult field: rows, "q1": rows if with_q1, "margin_g": rows if
    margin})``."""
    if _STATE is None:  # a Ray worker's first task (a local worker ran _init_worker)
        _init_worker(None)
    assert _STATE is not None
    obj = _STATE.object(key, payload)
    g = GraspBatch(**{k: torch.tensor(v) for k, v in grasps.items()})  # a copy: Ray's arrays are read-only
    r = six_direction_test(obj, g, protocol=Protocol.from_dict(protocol), hands=_STATE.hands, scenes=_STATE.scenes,
                           reference=reference, key=key, margin=margin)
    out = {f: getattr(r, f) for f in _ROW_FIELDS}
    if margin is not None:
        out["margin_g"] = r.margin_g
    if with_q1:
        from dgtr.hand.model import HandModel
        from sim_eval.metrics.q1 import q1

        if _STATE.q1_hand is None:
            _STATE.q1_hand = HandModel()
        q = np.zeros(len(g))
        ok = g.valid_mask().numpy()
        if ok.any():
            q[ok] = q1(_STATE.q1_hand, obj, g[torch.as_tensor(np.flatnonzero(ok))],
                       penetration_m=r.penetration_m[ok])
        out["q1"] = q
    return index, out


_ROW_FIELDS = ("held", "displacement", "rotation_deg", "reason", "penetration_m", "hand_depth_m")


@dataclasses.dataclass
class PoolHandle:
    """What :meth:`HoldTestPool.submit` returns: the queued chunks of one object."""

    result: HoldResult
    futures: list
    t0: float


class HoldTestPool:
    """Context-managed worker processes for :func:`six_direction_test`-style runs.

    Args:
        workers: processes; ``None`` = ``os.cpu_count()``.
        chunk: the smallest number of grasps per task (see the module doc).
    """

    def __init__(self, *, workers: int | None = None, chunk: int = 16) -> None:
        n = workers or os.cpu_count() or 1
        if n < 1:
            raise ValueError(f"workers: expected >= 1 or None, got {workers}")
        if chunk < 1:
            raise ValueError(f"chunk: expected >= 1, got {chunk}")
        self.workers, self.chunk = n, chunk
        self._ex: cf.ProcessPoolExecutor | None = None

    def __enter__(self) -> "HoldTestPool":
        self._ex = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                          initializer=_init_worker, initargs=(os.getpid(),))
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)
            self._ex = None

    def run(self, obj, grasps: GraspBatch, *, protocol: Protocol | str | None = None,
            reference: bool = False, q1: bool = False, margin: MarginSearch | bool = False) -> HoldResult:
        """Same contract as :func:`~sim_eval.physics.hold.six_direction_test` (``margin``
        too); with ``q1`` the result's ``q1 (B,)`` holds each grasp's Q1 too."""
        return self.collect(self.submit(obj, grasps, protocol=protocol, reference=reference, q1=q1, margin=margin))

    def run_many(self, jobs: Iterable[tuple[object, GraspBatch]], *, protocol: Protocol | str | None = None,
                 reference: bool = False, q1: bool = False, margin: MarginSearch | bool = False,
                 ahead: int | None = None) -> Iterator[HoldResult]:
        """:meth:`run` for each ``(obj, grasps)`` of ``jobs``, yielded in order, with up to
        ``ahead`` jobs (default: ``2 * workers``) queued beyond the one being collected.
        Results equal :meth:`run`'s; a result's ``seconds`` runs from its submission to its
        collection, so they overlap."""
        ahead = 2 * self.workers if ahead is None else ahead
        pending: collections.deque[PoolHandle] = collections.deque()
        for obj, grasps in jobs:
            pending.append(self.submit(obj, grasps, protocol=protocol, reference=reference, q1=q1, margin=margin))
            if len(pending) > ahead:
                yield self.collect(pending.popleft())
        while pending:
            yield self.collect(pending.popleft())

    def _payload(self, obj, protocol: Protocol):
        """What an object travels to its tasks as: here its pickled bytes (copied into each
        task), with its penetration points sampled first (~0.6 s of farthest-point sampling;
        cached on ``obj``, so pickled with it): once per object in the parent instead of
        once per worker and method in the workers."""
        penetration_points(obj, protocol.penetration_points)
        return pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)

    def submit(self, obj, grasps: GraspBatch, *, protocol: Protocol | str | None = None,
               reference: bool = False, q1: bool = False, margin: MarginSearch | bool = False) -> PoolHandle:
        """Queue ``grasps`` of ``obj`` (returns at once); :meth:`collect` waits for them."""
        if self._ex is None:
            raise RuntimeError("HoldTestPool: use it as a context manager (`with HoldTestPool() as pool:`)")
        if not isinstance(grasps, GraspBatch):
            raise TypeError(f"grasps: expected a GraspBatch, got {type(grasps).__name__}")
        t0 = time.perf_counter()
        protocol = resolve_protocol(protocol)
        B = len(grasps)
        result = HoldResult.empty(B, protocol)
        result.q1 = np.zeros(B) if q1 else None
        search = resolve_margin(margin)
        result.margin_g = None if search is None else np.zeros((B, 6))
        futures = []
        if B:
            key, pdict = object_key(obj), protocol.to_dict()
            payload = self._payload(obj, protocol)
            g = grasps.to(device="cpu")  # its own dtype: the input checks see what the method gave
            arrays = {f.name: getattr(g, f.name).detach().numpy() for f in dataclasses.fields(GraspBatch)}
            size = max(self.chunk, math.ceil(B / self.workers))
            for s in range(0, B, size):
                idx = np.arange(s, min(B, s + size))
                part = {k: v[s:s + size] for k, v in arrays.items()}
                futures.append(self._ex.submit(_work, key, payload, pdict, part, idx, reference, q1, search))
        return PoolHandle(result, futures, t0)

    @staticmethod
    def collect(handle: PoolHandle) -> HoldResult:
        """Wait for a :meth:`submit` ted object and return its result (a worker's exception
        propagates)."""
        result = handle.result
        for fut in cf.as_completed(handle.futures):
            idx, out = fut.result()
            for k, v in out.items():
                getattr(result, k)[idx] = v
        result.seconds = time.perf_counter() - handle.t0
        return result


def _with_penetration_points(payload: bytes, n_points: int) -> bytes:
    """A pickled object -> the same object pickled with its ``n_points`` penetration
    points sampled (a Ray task: one per object, on the cluster, not in the driver)."""
    obj = pickle.loads(payload)
    penetration_points(obj, n_points)
    return pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)


def init_ray(ray, *, address: str | None, workers: int | None) -> bool:
    """Connect to the cluster at ``address``, or start a local instance of ``workers``
    CPUs (``None``: all cores), unless Ray is already initialised (then it is used as
    it is). Returns whether this call started it (the caller then shuts it down)."""
    if ray.is_initialized():
        return False
    kwargs = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    if address is None:
        kwargs["num_cpus"] = workers or os.cpu_count() or 1
    ray.init(address=address, **kwargs)
    return True


class _RayExecutor:
    """``submit(fn, *args) -> concurrent.futures.Future`` over Ray tasks."""

    def __init__(self, ray) -> None:
        self._remote = ray.remote(num_cpus=1)(_work)
        self.prepare = ray.remote(num_cpus=1)(_with_penetration_points)

    def submit(self, fn, *args) -> cf.Future:
        assert fn is _work
        return self._remote.remote(*args).future()


class RayHoldTestPool(HoldTestPool):
    """:class:`HoldTestPool` on Ray (see the module doc).

    Args:
        address: a running cluster's address (``ray://HOST:10001``, ``HOST:6379`` or
            ``auto``); ``None`` starts a local Ray instance with ``workers`` CPUs.
        workers: the local instance's CPUs (``None``: all cores); ignored with ``address``
            (the cluster's CPUs decide).
        chunk: grasps per task.

    Every node needs this package installed at the same version; each object's bytes
    are put in Ray's object store once per object, not once per task. A Ray instance this pool started is shut down on exit.
    """

    def __init__(self, *, address: str | None = None, workers: int | None = None, chunk: int = 16) -> None:
        try:
            import ray
        except ImportError:
            from dgtr.errors import UsageError

            raise UsageError('--executor ray: Ray is not installed (pip install "dgtr-bench[ray]")') from None
        super().__init__(workers=workers, chunk=chunk)
        self.address, self._ray, self._started = address, ray, False
        # (object key, points) -> its prepared bytes' ref: one per object, not per method
        self._prepared: collections.OrderedDict[tuple, object] = collections.OrderedDict()

    def __enter__(self) -> "RayHoldTestPool":
        self._started = init_ray(self._ray, address=self.address, workers=self.workers)
        self._ex = _RayExecutor(self._ray)
        return self

    def close(self) -> None:
        self._ex = None
        self._prepared.clear()
        if self._started:
            self._ray.shutdown()
            self._started = False

    def _payload(self, obj, protocol: Protocol):
        """One object-store entry per object: its bytes with the penetration points
        sampled by a Ray task of its own (the chunks' tasks wait for it), so the driver
        neither samples nor copies the object per task."""
        k = (object_key(obj), protocol.penetration_points)
        ref = self._prepared.pop(k, None)
        if ref is None:
            raw = self._ray.put(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))
            ref = self._ex.prepare.remote(raw, protocol.penetration_points)
            if len(self._prepared) >= _KEEP_PREPARED:
                self._prepared.popitem(last=False)
        self._prepared[k] = ref  # the most recent last
        return ref
