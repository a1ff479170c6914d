"""The judge's limits: every protocol field typed and ranged, a per-grasp step and
wall-clock budget, and pool workers that exit with their parent. CPU, about a minute."""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from dgtr.errors import UsageError
from dgtr.grasp import GraspBatch
from dgtr.objects.model import ObjectModel
from sim_eval.physics.hold import JudgeHands, six_direction_test
from sim_eval.physics.protocol import (FIELD_RANGES, PRESETS, Protocol, UnknownProtocolError,
                                       UnknownProtocolFieldError, get_protocol)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def hands(hand64) -> JudgeHands:
    return JudgeHands(hand64)


@pytest.fixture(scope="module")
def box() -> ObjectModel:
    return ObjectModel([trimesh.creation.box(extents=(0.06, 0.06, 0.06))], name="box", dtype=torch.float64)


def _far_grasp() -> GraspBatch:
    """Palm 50 cm above a 6 cm box: simulated (not gated), never held."""
    return GraspBatch(torch.tensor([[0.0, 0.0, 0.5]], dtype=torch.float64), torch.eye(3, dtype=torch.float64)[None],
                      torch.zeros(1, 22, dtype=torch.float64), torch.ones(1, dtype=torch.float64))


# ---------------------------------------------------------------- every field typed and ranged
BAD = [
    (dict(timestep=1e-6), "timestep"),  # ran for ever
    (dict(timestep=1e999), "timestep"),  # inf: a table of zeros
    (dict(timestep=-1), "timestep"),
    (dict(timestep="abc"), "timestep"),
    (dict(timestep=None), "timestep"),
    (dict(timestep=True), "timestep"),
    (dict(kp="abc"), "kp"),  # `--set kp=abc` reaches the protocol as a string
    (dict(kp=float("nan")), "kp"),
    (dict(kp=0), "kp"),
    (dict(multiccd=1), "multiccd"),  # `--set multiccd=1` is an int
    (dict(multiccd="yes"), "multiccd"),
    (dict(early_exit="false"), "early_exit"),
    (dict(condim=5), "condim"),
    (dict(condim=4.5), "condim"),
    (dict(solref=0.02), "solref"),  # `--set solref=0.02` is a float
    (dict(solref=[0.02]), "solref"),
    (dict(solref=[-100.0, -10.0]), "solref"),  # MuJoCo's direct form: not supported
    (dict(solref=["a", 1.0]), "solref"),
    (dict(solimp=[0.9, 0.95]), "solimp"),
    (dict(solimp=[0.95, 0.9, 0.001]), "solimp"),  # dmin > dmax
    (dict(solimp=[0.9, 0.95, 0.001, 0.5, 2.0]), "solimp"),  # the scene fixes midpoint and power
    (dict(solimp=[0.9, 1.0, 0.001]), "solimp"),
    (dict(cone="round"), "cone"),
    (dict(integrator="rk5"), "integrator"),
    (dict(solver="newton"), "solver"),  # MuJoCo's names are case-sensitive here
    (dict(joint_limits=None), "joint_limits"),
    (dict(hold_time=1e9), "hold_time"),
    (dict(settle_time=0), "settle_time"),
    (dict(check_every=0), "check_every"),
    (dict(check_every=2.5), "check_every"),
    (dict(iterations=True), "iterations"),
    (dict(squeeze_points=10), "squeeze_points"),
    (dict(penetration_points=10 ** 400), "penetration_points"),
    (dict(penetration_gate=-0.001), "penetration_gate"),
    (dict(object_mass=0.1), "object_density, object_mass"),  # both set
    (dict(object_density=None), "object_density, object_mass"),  # neither
    (dict(object_mass=-1.0, object_density=None), "object_mass"),
    (dict(friction=11.0), "friction"),
    (dict(max_displacement=2.0), "max_displacement"),
    (dict(close_time=0.5), "close_time"),  # longer than settle_time
    (dict(name=3), "name"),
    (dict(max_seconds_per_grasp=0), "max_seconds_per_grasp"),
    (dict(max_steps_per_grasp=0), "max_steps_per_grasp"),
    (dict(timestep=1e-4), "max_steps_per_grasp"),  # in range, but 6 x 16667 hold steps
    (dict(timestpe=0.001), "did you mean timestep"),
]


@pytest.mark.parametrize("overrides, field", BAD, ids=[f"{f}-{next(iter(o.values()))!r}"[:40] for o, f in BAD])
def test_bad_protocol_value_is_refused(overrides, field):
    with pytest.raises(UsageError, match=field) as e:
        PRESETS["dexgraspnet"].replace(**overrides)  # what get_protocol("dexgraspnet", **overrides) does
    msg = str(e.value)
    assert "\n" not in msg and len(msg) < 1000, msg


def test_bad_values_from_the_command_line():
    from dgtr.learning.registry import parse_value  # how `bench run --set FIELD=VALUE` reads values

    for item in ("kp=abc", "multiccd=1", "solref=0.02", "cone=round", "check_every=2.5", "hold_time=1e9"):
        field, _, value = item.partition("=")
        with pytest.raises(UsageError, match=f"protocol field {field}: expected"):
            get_protocol("dexgraspnet", **{field: parse_value(value)})
    p = get_protocol("dexgraspnet", solref=parse_value("[0.02,1]"), kp=parse_value("1000"),
                     multiccd=parse_value("True"), check_every=parse_value("20"))
    assert p.solref == (0.02, 1.0) and p.kp == 1000.0 and p.multiccd is True and p.check_every == 20


def test_messages_name_the_range_and_the_value():
    with pytest.raises(UsageError) as e:
        get_protocol("dexgraspnet", timestep=1e-6)
    assert str(e.value) == "protocol field timestep: expected a number in [0.0001, 0.02] s, got 1e-06"
    with pytest.raises(UsageError, match="expected true/false, got 1"):
        get_protocol("dexgraspnet", multiccd=1)
    with pytest.raises(UsageError, match="'Euler', 'RK4', 'implicit', 'implicitfast'.*did you mean 'RK4'"):
        get_protocol("dexgraspnet", integrator="rk5")
    with pytest.raises(UsageError, match="plans 103002 steps.*raise max_steps_per_grasp"):
        get_protocol("dexgraspnet", timestep=1e-4)
    with pytest.raises(UsageError, match=r"got 10+\.\.\.$"):  # a huge value is cut short
        get_protocol("dexgraspnet", squeeze_points=10 ** 400)


def test_good_values_are_converted():
    p = get_protocol("dexgraspnet", solref=[0.02, 1], solimp=[0.9, 0.95, 0.001], kp=1000, check_every=10.0,
                     timestep=np.float64(0.002), squeeze_points=np.int64(2048), penetration_gate=None,
                     force_limit_scale=None, hold_time=1)
    assert p.solref == (0.02, 1.0) and all(type(x) is float for x in p.solref + p.solimp)
    assert type(p.kp) is float and p.kp == 1000.0
    assert type(p.check_every) is int and p.check_every == 10
    assert type(p.timestep) is float and type(p.squeeze_points) is int and type(p.hold_time) is float
    assert p.penetration_gate is None and p.force_limit_scale is None
    assert Protocol.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    for preset in PRESETS.values():
        assert Protocol.from_dict(json.loads(json.dumps(preset.to_dict()))) == preset
    # every value the module doc reports as measured is accepted
    get_protocol("dexgraspnet", timestep=0.001, kp=1000.0, multiccd=True, squeeze_points=16384,
                 settle_time=0.6, solref=(0.005, 1.0), joint_limits="mjcf")
    get_protocol("dexgraspnet", kp=1e9, force_limit_scale=None, timestep=0.01)  # tests/test_physics' divergence
    get_protocol("dexgraspnet", timestep=1e-4, max_steps_per_grasp=200_000)  # the suggested fix


def test_every_field_has_a_declared_range():
    fields = [f.name for f in dataclasses.fields(Protocol)]
    assert set(fields) == set(FIELD_RANGES), set(fields) ^ set(FIELD_RANGES)
    for name in fields:
        assert f"        {name}: " in Protocol.__doc__  # the docs list every range, made from the table

    @dataclasses.dataclass(frozen=True)
    class WithNewField(Protocol):
        new_knob: float = 1.0

    with pytest.raises(AssertionError, match="new_knob: no entry in FIELD_RANGES"):
        WithNewField()


def test_error_classes():
    with pytest.raises(UnknownProtocolError) as e:
        get_protocol("dexgraspnt")
    assert isinstance(e.value, UsageError) and isinstance(e.value, KeyError)
    assert str(e.value).startswith("unknown protocol 'dexgraspnt'; did you mean 'dexgraspnet'?")
    assert e.value.exit_code == 2
    for bad in (lambda: get_protocol("dexgraspnet", timestpe=1), lambda: PRESETS["dexgraspnet"].replace(kpp=1),
                lambda: Protocol.from_dict({"kpp": 1})):
        with pytest.raises(UnknownProtocolFieldError, match="did you mean kp|did you mean timestep") as e:
            bad()
        assert isinstance(e.value, UsageError) and isinstance(e.value, TypeError)


# ---------------------------------------------------------------- the per-grasp budget
def test_planned_steps_are_checked_up_front():
    p = PRESETS["dexgraspnet"]
    assert p.planned_steps == 100 + 6 * 556 == 3436 and PRESETS["dexgraspbench"].planned_steps == 200 + 6 * 500
    assert get_protocol("dexgraspnet", max_steps_per_grasp=3436).planned_steps == 3436
    with pytest.raises(UsageError, match="plans 3436 steps per grasp"):
        get_protocol("dexgraspnet", max_steps_per_grasp=3435)


def test_wall_clock_budget_fails_the_grasp_with_reason_budget(box, hands):
    p = get_protocol("dexgraspnet", max_seconds_per_grasp=1e-6)
    for reference in (False, True):
        r = six_direction_test(box, _far_grasp(), protocol=p, hands=hands, reference=reference)
        assert (r.reason == "budget").all() and not r.held.any(), r.reason
        assert np.isnan(r.displacement).all() and r.grasp_reason.tolist() == ["budget"]
        assert r.summary()["failure_reasons"] == {"budget": 1}


def test_step_budget_cuts_a_grasp_short(box, hands, monkeypatch):
    # early exits off: every direction runs its full 556 steps
    slow = dict(early_exit=False, early_success=False, penetration_gate=None)
    full = get_protocol("dexgraspnet", max_steps_per_grasp=3436, **slow)  # exactly the planned steps: enough
    for reference in (False, True):
        r = six_direction_test(box, _far_grasp(), protocol=full, hands=hands, reference=reference)
        assert set(r.reason[0]) <= {"slipped", "lost_contact"}, r.reason
    # the up-front check refuses a budget below the planned steps; switch it off to reach the backstop
    monkeypatch.setattr(Protocol, "planned_steps", property(lambda self: 0))
    short = get_protocol("dexgraspnet", max_steps_per_grasp=100 + 556 + 300, **slow)  # runs out in direction 2
    for reference in (False, True):
        r = six_direction_test(box, _far_grasp(), protocol=short, hands=hands, reference=reference)
        assert (r.reason == "budget").all(), r.reason


def test_default_budgets_change_nothing(hands):
    from dgtr.data.mini import mini_available
    from dgtr.data.specs import open_dataset

    if not mini_available():
        pytest.skip("the bundled mini benchmark is missing")
    ds = open_dataset("mini:test")
    code = ds.codes[0]
    obj, g = ds.load_object(code), ds.grasps(code, dtype=torch.float64)
    few = g[torch.arange(3) * (len(g) // 3)]
    base = six_direction_test(obj, few, hands=hands)
    roomy = six_direction_test(obj, few, hands=hands,
                               protocol=get_protocol("dexgraspnet", max_steps_per_grasp=10_000_000,
                                                     max_seconds_per_grasp=3600.0))
    assert base.held.any()  # real grasps, so the comparison means something
    for k in ("held", "displacement", "rotation_deg", "reason", "penetration_m"):
        np.testing.assert_array_equal(getattr(base, k), getattr(roomy, k), err_msg=k)


# ---------------------------------------------------------------- pool workers exit with their parent
ORPHAN_SCRIPT = r"""
import time
import torch, trimesh
from dgtr.grasp import GraspBatch
from dgtr.objects.model import ObjectModel
from sim_eval.physics.pool import HoldTestPool
from sim_eval.physics.protocol import get_protocol
torch.set_num_threads(1)
box = ObjectModel([trimesh.creation.box(extents=(0.06, 0.06, 0.06))], name="box", dtype=torch.float64)
g = GraspBatch(torch.tensor([[0.0, 0.0, 0.5]], dtype=torch.float64), torch.eye(3, dtype=torch.float64)[None],
               torch.zeros(1, 22, dtype=torch.float64), torch.ones(1, dtype=torch.float64))
with HoldTestPool(workers=1) as pool:
    pool.run(box, g, protocol=get_protocol("dexgraspnet", hold_time=0.05))  # a worker is alive and has worked
    print(*[p.pid for p in pool._ex._processes.values()], flush=True)
    time.sleep(600)
"""


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, ppid) of ``pid`` from /proc, or ``None`` if there is no such process."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = text.rpartition(")")[2].split()  # after "pid (comm)": the comm may hold spaces
    return fields[0], int(fields[1])


def _alive(pid: int) -> bool:
    s = _stat(pid)
    return s is not None and s[0] not in ("Z", "X")  # a zombie has exited (its new parent reaps it)


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            s = _stat(int(d.name))
            if s is not None and s[1] == pid:
                out.append(int(d.name))
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_pool_workers_exit_when_the_parent_is_killed():
    proc = subprocess.Popen([sys.executable, "-c", ORPHAN_SCRIPT], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    watchdog = threading.Timer(300, proc.kill)  # a hung start never hangs the suite
    watchdog.start()
    started: list[int] = []
    try:
        line = proc.stdout.readline()
        assert line.strip(), f"the script printed no worker pids: {proc.stderr.read() if proc.poll() else ''}"
        workers = [int(x) for x in line.split()]
        children = _children(proc.pid)
        trackers = [c for c in children if "resource_tracker" in _cmdline(c)]
        started = workers + trackers
        assert workers and set(workers) <= set(children), (workers, children)
        assert trackers, [(c, _cmdline(c)) for c in children]
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and any(_alive(p) for p in started):
            time.sleep(0.2)
        left = {p: _cmdline(p) for p in started if _alive(p)}
        assert not left, f"still alive 10 s after the parent was killed: {left}"
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in started:  # only processes this test started, by pid
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
