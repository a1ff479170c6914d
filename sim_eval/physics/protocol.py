"""Hold-test protocols: one frozen dataclass, named presets, every field overridable.

    protocol = get_protocol("dexgraspnet", timestep=0.001)   # a preset with overrides
    manifest["protocol"] = protocol.to_dict()                  # serialisable for a run record

Two presets (:data:`PRESETS`):

``dexgraspnet`` (default) -- DexGraspNet's Isaac Gym six-direction test, in MuJoCo:
    the hand starts at the grasp's joints and its position actuators target the joints
    *pre-squeezed* toward the object (:mod:`sim_eval.physics.squeeze`); the object is
    free, density 500 kg/m^3; a 9.8 m/s^2 load along each of +-x, +-y, +-z of the object
    frame for 100/60 s; success = still touching the hand and within 2 cm / 15 deg of
    where the squeeze alone settled it. Grasps penetrating the object by more than 5 mm
    fail before any simulation.

``dexgraspbench`` -- DexGraspBench's evaluator, on its own hand (MuJoCo Menagerie's
    ShadowHand, ``hand = "menagerie"``): the hand starts at a pre-grasp (joints x 0.9),
    its targets are interpolated to the grasp over 0.4 s and on to a squeeze pose
    (joints x 1.1) over 0.4 s, then 10 N per kg of object mass (object fixed at 0.1 kg,
    so 1 N) is applied for 2 s in each direction; success = the object within 5 cm and
    15 deg of where it was before the hand closed; friction 0.6 (torsional 0.02);
    a grasp whose pre-grasp has a contact deeper than 1 cm fails untested.

Why the MuJoCo numbers are what they are (measured on the 1,141 shared DexGraspNet
grasps, see ``sim_eval/physics/README.md``):

- ``margin = 0``: MuJoCo 4 detects a pair within ``margin + gap`` but only pushes
  within ``margin``; any positive margin makes objects hover on a cushion.
- ``kp`` with the MJCF torque limits (``forcerange``): the squeeze targets lie beyond
  the contact, so the actuators sit at their torque limit -- the limit, not ``kp``,
  sets the grip force. Without the limits a stiff ``kp`` sinks fingers 1-2 cm into
  the object and throws it.
- ``kp`` and ``timestep`` go together: a finger joint (armature 1 g m^2) under
  ``kp`` oscillates at ``sqrt(kp / 0.001)`` rad/s and the semi-implicit step is stable
  only for ``omega * dt < 2``: kp 1000 needs dt <= 1 ms (at 1/240 s it diverges);
  ``kp = 200`` with ``dt = 3 ms`` gives ``omega dt = 1.34`` and, because the actuators
  are saturated anyway, the same grip at a third of the steps. Measured on the 1,141
  shared grasps (joint_limits none): dt 2 ms -> 92.6% success_all, controls 1.4 / 0.0 /
  0.6%; dt 3 ms -> 92.3%, controls 1.6 / 0.0 / 0.5%, in 3/4 of the wall time.
- ``cone = elliptic`` with ``impratio = 100`` (10 until issue 27's third session):
  elliptic cones are MuJoCo's exact Coulomb model and a high impratio makes friction
  nearly hard (little creep), which is what a PhysX-style high-friction hold needs. With
  the squeeze below, 100 against 10 on the 1,141 shared grasps: success_all 93.95 ->
  94.48%, success_any 97.98 -> 97.90%, every control the same or lower (1000 alone,
  with the old squeeze: 93.51% against 10's 92.11%). ``condim = 4`` adds torsional
  friction so an object pinched between two fingertips does not spin about the
  contact axis.
- ``noslip_iterations = 10``: MuJoCo's friction is a soft constraint, so a held object
  creeps (about 0.5 mm/s and 3 deg/s under gravity, measured) and long holds drift past
  the 2 cm / 15 deg limits; the no-slip post-solver removes that creep. On 60 shared
  grasps (12 per object) it raised success_all from 77% to 88%; a longer settle
  (0.6 s) or stiffer contacts (solref 0.005) did not help (78%, 77%).
- ``multiccd = False``: one contact per convex pair instead of several -- fewer
  contacts, cheaper steps (mj_step 10-40% faster on the shared objects). Multi-contact
  CCD (MuJoCo's default) was meant to stop fingertips pivoting on flat pieces (the
  plate), but on all 1,141 grasps it measured success_all 86.5% vs 86.2% (plate 78.8%
  vs 78.0%) with palm_away 2.1% vs 1.9% -- no real gain, one control over 2%. On the
  quick subset (24 grasps per object, 120 positives) 80.8% vs 80.0%.
- ``squeeze_points = 2000`` spread by ``squeeze_sampling = "fps"`` (issue 27's third
  session; 1024 uniform at random before): DexGraspNet's own squeeze point set -- its
  ``validate_grasps.py`` builds its ``HandModel`` with ``n_surface_points=2000``, which
  gives each link the floor of its area share (the palm the remainder) and spreads them
  by farthest-point sampling over the same capsules and boxes. On the 1,141 shared
  grasps (impratio 10): success_all 92.11 -> 93.95%, success_any 96.76 -> 97.98%;
  palm-offset 1.75 -> 1.67%, other-object 0.46 -> 0.46%, open-hand 0.00 -> 0.09%. 2000
  uniform points gave 92.46 / 96.23 and 1024 farthest-point ones 92.99 / 96.84: the even
  cover, not the count alone, is what matters (a clump-free cover leaves no touching link
  without a sample inside the 1 mm admission threshold). Starting the hand at the
  squeezed joints as DexGraspNet's script also does (``closing = "squeeze_start"``)
  holds more positives (96.41 / 98.69%) and more controls too (palm-offset 3.42%,
  other-object 1.03%, open-hand 1.14%): rejected. The earlier measurements of the count:
  ``squeeze_points = 1024`` (random): the squeeze picks each link's deepest/nearest point from
  the hand's sampled surface points; with 1024 (24 per distal link, several mm apart)
  a touching link often has no sample within the 1 mm admission threshold and gets no
  squeeze. Median fingertip motion of the squeeze targets (largest point motion per
  distal link, 55 grasps): 7.2 mm at 1024 points, 10.8 mm at 4096, 11.7 mm at 16384.
  Denser points grip harder, and also grip the controls: 4096 with multiccd on all
  1,141 grasps gave success_all 88.3% (mug 89.4, banana 93.2, plate 80.9, bottle 87.9,
  camera 90.8) but palm_away 3.1% (mug 5.3%, bottle 6.0%: fingers still curl around
  the object from 5 cm away), so it is not the default. Quick subset: 85.0% (4096),
  87.5% (4096 + multiccd), 85.0% (16384, palm_away 3.3%).
- The squeeze energy is DexGraspNet's ``(target - p).square().sum()`` (its
  ``validate_grasps.py``), i.e. the SUM of SQUARED distances, one step of 500 on the
  joints: ``dq = 2 * 500 * 1 mm * J^T n = J^T n`` -- about 10 mm of fingertip motion
  here. A sum of plain distances would be ``500 * J^T n`` (about 110 mm median: every
  finger slams to its joint limit), so it is not what DexGraspNet does. We did not
  reproduce the prototype's 18 mm (unverified guess: a different point set or
  measure -- DexGraspNet samples its visual meshes, we sample collision capsules).
- ``kp = 200`` (then at ``timestep = 0.002``) kept: the prototype's ``timestep = 0.001, kp = 1000``
  measured the same 80.0% on the quick subset (controls equal) at twice the steps.
- ``friction = 3.0`` for DexGraspNet (its PhysX value), ``0.6`` for DexGraspBench.
- ``early_success_time = 0.03`` s (0.25 s until the [harness] issue, 0.1 s, then 0.05 s
  in issue 27): a held direction stops after 0.03 s of projected rest, 1.5 contact time
  constants (``solref`` 0.02 s) -- one check (``check_every`` 10 steps of 3 ms). And
  ``settle_rest_speed = 0.01`` m/s (issue 27; before it the settle always ran the whole
  0.3 s): the settle ends once the object and the hand have moved slower than that for
  ``early_success_time``. Both are shortcuts for the full-length hold, and issue 27
  checked them against it grasp by grasp (``early_success = false`` and
  ``settle_rest_speed = 0``: the whole settle, then every direction held for its whole 1.67 s; ``scripts/compare_verdicts.py``): on the 25,806 (grasp, direction)
  pairs of the shared sample and its three controls (4,301 grasps), 10 verdicts differ from
  the full-length hold's (0.05 s and the whole settle: 5; 0.03 s alone 9, the early settle
  alone 8), gt success_all 92.11% against the full hold's 91.94% (the same as at 0.05 s),
  every control's rate within 0.01 points; on 1,700 of Table 1's ``mini:test`` predictions
  (every method, re-judged with ``file:``) 14 of 10,200 differ, the same 14 as at 0.05 s,
  and none differs from the 0.05 s verdicts. Fewer Newton iterations for ``noslip``
  (5 instead of 10, 1.11x faster) was rejected: it changes the physics, not just when it
  stops (93 of the 25,806 differ from the full-length hold). ``dexgraspbench`` has no early
  success and no early end of the closing: DexGraspBench's evaluator holds every direction
  for its whole 2 s.
  The commands and timings: ``sim_eval/physics/README.md``.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
from typing import Any, Mapping, NamedTuple

from dgtr.errors import UsageError

__all__ = ["Protocol", "PRESETS", "DIRECTIONS", "FIELD_RANGES", "get_protocol", "UnknownProtocolError",
           "UnknownProtocolFieldError"]

#: The six load directions in the object frame, in this order everywhere: (6, 3).
DIRECTIONS: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
    (0.0, -1.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, -1.0),
)
DIRECTION_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")


class UnknownProtocolError(UsageError, KeyError):
    """A protocol name that is not in :data:`PRESETS` (also a ``KeyError``: a failed lookup)."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return " ".join(str(self.args[0]).split())


class UnknownProtocolFieldError(UsageError, TypeError):
    """An override naming no :class:`Protocol` field (also the ``TypeError`` that
    ``dataclasses.replace`` raises for an unknown keyword)."""


class _Range(NamedTuple):
    """One field's declared type and range; see :data:`FIELD_RANGES`."""

    kind: str  # "float", "int", "bool", "str", "enum", "solref" or "solimp"
    low: float | None = None
    high: float | None = None
    unit: str = ""
    open_low: bool = False  # the low end is excluded: (low, high]
    optional: bool = False  # None is allowed
    choices: tuple = ()  # an "enum"'s strings, or the only values an "int" may take


def _num(low: float, high: float, unit: str = "", *, open_low: bool = False, optional: bool = False) -> _Range:
    return _Range("float", low, high, unit, open_low, optional)


def _int(low: int, high: int, *, choices: tuple = ()) -> _Range:
    return _Range("int", low, high, choices=choices)


def _enum(*choices: str) -> _Range:
    return _Range("enum", choices=choices)


_BOOL, _STR = _Range("bool"), _Range("str")

#: Every :class:`Protocol` field's type and range, checked (and converted) on
#: construction. A field missing here fails at import. The ranges hold both presets and
#: every value the module doc reports as measured; ``kp`` reaches 1e9 so that a
#: deliberately diverging run (the "unstable" test) stays expressible.
FIELD_RANGES: dict[str, _Range] = {
    "name": _STR,
    "closing": _enum("squeeze_gradient", "squeeze_start", "pregrasp_squeeze"),
    "squeeze_threshold": _num(0.0, 0.05, "m"),
    "squeeze_distance": _num(0.0, 0.05, "m"),
    "squeeze_step": _num(0.0, 1e5),
    "squeeze_points": _int(17, 65536),
    "squeeze_sampling": _enum("random", "fps"),
    "pregrasp_factor": _num(0.0, 2.0),
    "squeeze_factor": _num(0.0, 2.0),
    "timestep": _num(1e-4, 0.02, "s"),
    "integrator": _enum("Euler", "RK4", "implicit", "implicitfast"),
    "solver": _enum("PGS", "CG", "Newton"),
    "iterations": _int(1, 1000),
    "ls_iterations": _int(1, 1000),
    "friction": _num(0.0, 10.0),
    "torsional_friction": _num(0.0, 0.1, "m"),
    "condim": _int(1, 6, choices=(1, 3, 4, 6)),
    "cone": _enum("elliptic", "pyramidal"),
    "impratio": _num(0.0, 1000.0, open_low=True),
    "solref": _Range("solref"),
    "solimp": _Range("solimp"),
    "noslip_iterations": _int(0, 1000),
    "multiccd": _BOOL,
    "kp": _num(0.0, 1e9, "N m/rad", open_low=True),
    "kv": _num(0.0, 1e4, "N m s/rad"),
    "force_limit_scale": _num(0.0, 100.0, open_low=True, optional=True),
    "hand": _enum("openai", "menagerie"),
    "hand_solref": _Range("solref", optional=True),
    "hand_solimp": _Range("solimp", optional=True),
    "contact_gate": _num(0.0, 0.1, "m", optional=True),
    "force_limit": _num(0.0, 1000.0, "N m", open_low=True, optional=True),
    "joint_damping": _num(0.0, 100.0, "N m s/rad", optional=True),
    "joint_armature": _num(0.0, 1.0, "kg m^2", optional=True),
    "joint_frictionloss": _num(0.0, 100.0, "N m", optional=True),
    "joint_limits": _enum("mjcf", "simulated", "none"),
    "hand_self_collision": _BOOL,
    "object_density": _num(0.0, 1e5, "kg/m^3", open_low=True, optional=True),
    "object_mass": _num(0.0, 100.0, "kg", open_low=True, optional=True),
    "settle_time": _num(0.0, 10.0, "s", open_low=True),
    "close_time": _num(0.0, 10.0, "s"),
    "hold_time": _num(0.0, 60.0, "s", open_low=True),
    "load_per_kg": _num(0.0, 100.0, "N/kg"),
    "max_displacement": _num(0.0, 1.0, "m", open_low=True),
    "max_rotation_deg": _num(0.0, 180.0, "deg", open_low=True),
    "reference_pose": _enum("settled", "start"),
    "require_contact": _BOOL,
    "penetration_gate": _num(0.0, 0.1, "m", optional=True),
    "penetration_points": _int(16, 1_000_000),
    "check_every": _int(1, 10_000),
    "early_exit": _BOOL,
    "lost_contact_time": _num(0.0, 60.0, "s", open_low=True),
    "early_success": _BOOL,
    "early_success_time": _num(0.0, 60.0, "s", open_low=True),
    "early_success_margin": _num(0.0, 1.0, open_low=True),
    "settle_rest_speed": _num(0.0, 1.0, "m/s"),
    "max_steps_per_grasp": _int(1, 10_000_000),
    "max_seconds_per_grasp": _num(0.0, 3600.0, "s", open_low=True),
}


def _expected(r: _Range) -> str:
    """What a field accepts, in words (error messages and the generated docs)."""
    if r.kind == "float":
        text = f"a number in {'(' if r.open_low else '['}{r.low:g}, {r.high:g}]" + (f" {r.unit}" if r.unit else "")
        return f"None or {text}" if r.optional else text
    if r.kind == "int":
        return f"one of {', '.join(map(str, r.choices))}" if r.choices else f"an integer in [{r.low}, {r.high}]"
    if r.kind == "enum":
        return "one of " + ", ".join(map(repr, r.choices))
    if r.kind == "solref":
        return ("None or " if r.optional else "") + "2 numbers (timeconst s in (0, 1], dampratio in (0, 10])"
    if r.kind == "solimp":
        return (("None or " if r.optional else "") + "3 numbers (dmin, dmax, width m) with 0 < dmin <= dmax < 1 "
                "and width in (0, 1] (midpoint and power are fixed by the scene)")
    return {"bool": "true/false", "str": "a non-empty string"}[r.kind]


def _real(v: Any) -> float | None:
    """``v`` as a finite float if it is a real number (not a bool), else ``None``."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        return None
    try:
        x = float(v)
    except OverflowError:  # an int beyond float range
        return None
    return x if math.isfinite(x) else None


def _numbers(v: Any, n: int) -> tuple[float, ...] | None:
    """``v`` (a list or tuple of ``n`` finite real numbers) as a tuple of floats, else ``None``."""
    if not isinstance(v, (list, tuple)) or len(v) != n:
        return None
    xs = tuple(_real(x) for x in v)
    return None if any(x is None for x in xs) else xs


def _convert(name: str, r: _Range, v: Any) -> Any:
    """``v`` checked against ``r`` and converted to the field's type (see :class:`Protocol`)."""
    shown = repr(v) if len(repr(v)) <= 60 else repr(v)[:57] + "..."
    bad = UsageError(f"protocol field {name}: expected {_expected(r)}, got {shown}")
    if v is None and r.optional:
        return None
    if r.kind == "float":
        x = _real(v)
        if x is None or not (r.low < x if r.open_low else r.low <= x) or not x <= r.high:
            raise bad
        return x
    if r.kind == "int":
        ok = isinstance(v, numbers.Integral) and not isinstance(v, bool)
        if not (ok or (isinstance(v, float) and v.is_integer())):  # 10.0 -> 10, 2.5 refused
            raise bad
        i = int(v)
        if (r.choices and i not in r.choices) or not r.low <= i <= r.high:
            raise bad
        return i
    if r.kind == "bool":
        if not isinstance(v, bool):
            raise bad
        return v
    if r.kind == "enum":
        if v not in r.choices:
            lower = {c.lower(): c for c in r.choices}
            hint = difflib.get_close_matches(v.lower(), lower, n=1) if isinstance(v, str) else []
            raise UsageError(f"{bad}" + (f"; did you mean {lower[hint[0]]!r}?" if hint else ""))
        return v
    if r.kind == "str":
        if not isinstance(v, str) or not v:
            raise bad
        return v
    if r.kind == "solref":
        xs = _numbers(v, 2)
        if xs is None or not (0 < xs[0] <= 1 and 0 < xs[1] <= 10):
            raise bad
        return xs
    if r.kind == "solimp":
        xs = _numbers(v, 3)
        if xs is None or not (0 < xs[0] <= xs[1] < 1 and 0 < xs[2] <= 1):
            raise bad
        return xs
    raise AssertionError(f"FIELD_RANGES[{name!r}]: unknown kind {r.kind!r}")


@dataclasses.dataclass(frozen=True)
class Protocol:
    """Every parameter of one hold test (see the module doc for the reasons).

    Closing (how the actuator targets are made):
        closing: ``"squeeze_gradient"`` (DexGraspNet: start at the grasp, targets one
            gradient step into the object), ``"squeeze_start"`` (the same targets, and the
            hand also starts at them, as DexGraspNet's ``validate_grasps.py`` sets both its
            initial joints and its targets to the squeezed joints) or ``"pregrasp_squeeze"`` (DexGraspBench:
            start at ``pregrasp_factor * joints``, targets ramp to the grasp, then to
            ``squeeze_factor * joints`` over ``close_time``).
        squeeze_threshold: m; a link's deepest/nearest hand point counts if it is
            within this distance of the object.
        squeeze_distance: m; how far that point's target lies inside the object.
        squeeze_step: the gradient step size on the joints (DexGraspNet: 500).
        squeeze_points: hand surface points (over all links) the squeeze picks each
            link's deepest/nearest point from; the gate is independent of it.
        squeeze_sampling: how those points are spread (:class:`~dgtr.hand.model.HandModel`'s
            ``surface_sampling``): ``"random"`` (uniform by area) or ``"fps"``
            (DexGraspNet's: per link, farthest-point sampling of a dense cover).
    Simulation:
        timestep: s. integrator: MuJoCo integrator name. solver, iterations,
            ls_iterations: MuJoCo solver settings.
        friction: sliding coefficient (hand and object; MuJoCo takes the max).
        torsional_friction: m, used when ``condim >= 4``.
        condim: 3 (no torsion) or 4 (torsional friction) or 6.
        joint_limits: ``"mjcf"`` clamps each grasp's joints (and the actuator targets)
            into the MJCF limits and simulates limited joints; ``"none"`` simulates the
            grasp as given, with unlimited joints and actuator targets. About half of
            DexGraspNet's validated grasps lie outside the MJCF limits (by up to 0.58 rad);
            clamping them is what pushes 56 of the 58 gated positives past the 5 mm
            penetration gate (2 exceed it unclamped). ``dexgraspnet`` uses ``"none"``,
            as DexGraspNet's Isaac test did not enforce them: on the 1,141 shared grasps
            success_all 86.2% -> 92.6% (controls: palm away 1.9 -> 1.4%, open hand 0 -> 0%,
            other object 0.6 -> 0.6%). ``dexgraspbench`` uses ``"simulated"`` (its hand's
            joints are limited, its targets not). A method's joint-limit violations are a separate matter for its table.
            ``"simulated"``: the joints are limited in the simulation only -- the grasp
            starts as given and the actuator targets are not clamped; MuJoCo's limit
            constraints push the joints back in (DexGraspBench: its hand's joints have
            ranges, its position targets none).
        cone: ``"elliptic"`` or ``"pyramidal"``. impratio: friction-to-normal
            impedance ratio.
        solref: contact (timeconst s, dampratio). solimp: contact impedance
            (dmin, dmax, width m) -- MuJoCo's defaults.
        noslip_iterations: MuJoCo's no-slip post-solver; > 0 removes the creep that
            soft friction constraints otherwise allow under a steady load.
        multiccd: several contacts per convex pair (MuJoCo 4's default) instead of one.
        kp: position-actuator stiffness, N m/rad. kv: actuator damping N m s/rad.
        force_limit_scale: multiplies the MJCF's per-joint torque limits (``None``:
            no torque limits at all -- documented as a bad idea).
        hand: the simulated hand. ``"openai"``: DexGraspNet's (OpenAI's ShadowHand model,
            :mod:`dgtr.hand.mjcf`; capsules and boxes). ``"menagerie"``: DexGraspBench's (MuJoCo
            Menagerie's E3M5, :mod:`sim_eval.physics.menagerie_hand`; mesh fingertips,
            coupled distal joints), fetched once with ``bench assets fetch``.
        hand_solref, hand_solimp: the hand geoms' own contact parameters (``None``: the
            protocol's ``solref``/``solimp``, as the object's); MuJoCo mixes the two geoms'
            values of a contact half and half. DexGraspBench: (0.005, 1), (0.5, 0.99, 1e-4)
            on its hand, MuJoCo's defaults on the object.
        force_limit: N m; one torque limit for every actuator instead of the MJCF's
            (DexGraspBench's hand: 3 N m on every joint); ``None`` keeps the MJCF's x
            ``force_limit_scale``.
        joint_damping, joint_armature, joint_frictionloss: every hand joint's damping
            (N m s/rad), armature (kg m^2) and dry friction (N m) instead of the MJCF's
            (0.1, 0.001, 0.001); ``None`` keeps the MJCF's. DexGraspBench's hand: 0.05,
            0.0002, 0.01.
        hand_self_collision: whether non-adjacent hand links collide with each other.
        object_density: kg/m^3, or ``None`` when ``object_mass`` is given.
        object_mass: kg, fixed total mass (density set to match), or ``None``.
    Phases:
        settle_time: s without load (the squeeze alone), shared by all directions.
        close_time: s of closing, part of the settle: ``pregrasp_squeeze``'s ramp; under
            ``squeeze_gradient`` (if > 0) the targets ramp linearly from the grasp's joints
            to the squeezed ones instead of stepping there (measured: fewer positives held,
            see ``sim_eval/physics/README.md``; 0 for ``dexgraspnet``).
        hold_time: s of load per direction.
        load_per_kg: N/kg applied to the object along each direction (9.8 is gravity:
            the hand's gravity is compensated, so gravity on the object alone is this
            force at its centre of mass).
    Success:
        max_displacement: m; max_rotation_deg: deg, of the object relative to its
            reference pose. reference_pose: ``"settled"`` (the pose the settle ended in,
            every direction measured from there) or ``"start"`` (DexGraspBench: the
            object's pose before the hand closed, so what the closing moves counts). require_contact: the object must touch the hand at the end.
        penetration_gate: m; grasps whose start pose penetrates deeper fail
            ("penetration") without simulation; ``None`` disables the gate.
        penetration_points: object surface points used by the gate.
        contact_gate: m; also fail (``"penetration"``) a grasp whose simulated hand, at its
            start pose, has a hand-object or hand-hand contact deeper than this
            (DexGraspBench's rule, 0.01 m at its pre-grasp); ``None``: no such gate.
    Speed:
        check_every: steps between checks of the failure criteria.
        early_exit: stop a direction as soon as it has clearly failed (moved beyond
            ``max_displacement`` / rotated beyond ``max_rotation_deg``, or lost contact
            for ``lost_contact_time``).
        lost_contact_time: s without any hand-object contact that counts as lost.
        early_success: stop a direction early as held once, for ``early_success_time``
            s in a row, the object touches the hand and its pose error *extrapolated to
            the end of the hold at its current linear and angular speed* stays under
            ``early_success_margin`` x the limits. MuJoCo's soft contacts never come
            fully to rest (a held object creeps at ~0.5 mm/s and a few deg/s), so a
            plain at-rest test never fires; the extrapolation bounds the creep. The
            validation script reports its agreement with full-length runs.
        settle_rest_speed: m/s; 0 settles for the whole ``settle_time``. Above 0 (0.01
            for ``dexgraspnet``) the settle ends early, after any closing ramp, once for
            ``early_success_time`` s in a row the object's linear speed, its angular
            speed times 0.1 m and every hand joint's speed times 0.1 m (a point a hand's
            length from the axis) stay under it; ``settle_time`` is then the longest
            settle. The directions start from that state and measure against its pose.
    Budget (per grasp, settle and all six directions together):
        max_steps_per_grasp: ``mj_step`` s. A protocol whose planned steps
            (:attr:`planned_steps`: settle + 6 x hold) exceed it is refused here; while
            running it is a backstop. max_seconds_per_grasp: s of wall clock. A grasp
            that runs out of either fails with reason ``"budget"`` in all six directions
            (:mod:`sim_eval.physics.simulate`). A normal grasp needs 3,436 steps
            (``dexgraspnet``) or 3,200 (``dexgraspbench``) and well under a second.
    Values: every field is checked against :data:`FIELD_RANGES` on construction (ranges
    below) and a bad one raises :class:`~dgtr.errors.UsageError` naming it. A float
    field takes any finite real number (an int is stored as a float), never a bool or a
    string; an int field takes an int or an integral float (``10.0`` is stored as
    ``10``, ``2.5`` is refused), never a bool; a bool field only ``True``/``False``;
    ``solref`` and ``solimp`` take lists or tuples and store tuples of floats
    (``solref`` only in MuJoCo's positive (timeconst, dampratio) form; ``solimp`` only
    its first three numbers, the scene fixes midpoint 0.5 and power 2).
    """

    name: str = "dexgraspnet"
    closing: str = "squeeze_gradient"
    squeeze_threshold: float = 0.001
    squeeze_distance: float = 0.001
    squeeze_step: float = 500.0
    squeeze_points: int = 2000
    squeeze_sampling: str = "fps"
    pregrasp_factor: float = 0.9
    squeeze_factor: float = 1.1
    timestep: float = 0.003
    integrator: str = "implicitfast"
    solver: str = "Newton"
    iterations: int = 50
    ls_iterations: int = 20
    friction: float = 3.0
    torsional_friction: float = 0.005
    condim: int = 4
    cone: str = "elliptic"
    impratio: float = 100.0
    solref: tuple[float, float] = (0.02, 1.0)
    solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)
    noslip_iterations: int = 10
    multiccd: bool = False
    kp: float = 200.0
    kv: float = 0.0
    force_limit_scale: float | None = 1.0
    hand: str = "openai"
    hand_solref: tuple[float, float] | None = None
    hand_solimp: tuple[float, float, float] | None = None
    contact_gate: float | None = None
    force_limit: float | None = None
    joint_damping: float | None = None
    joint_armature: float | None = None
    joint_frictionloss: float | None = None
    joint_limits: str = "none"
    hand_self_collision: bool = True
    object_density: float | None = 500.0
    object_mass: float | None = None
    settle_time: float = 0.3
    close_time: float = 0.0
    hold_time: float = 100.0 / 60.0
    load_per_kg: float = 9.8
    max_displacement: float = 0.02
    max_rotation_deg: float = 15.0
    reference_pose: str = "settled"
    require_contact: bool = True
    penetration_gate: float | None = 0.005
    penetration_points: int = 4096
    check_every: int = 10
    early_exit: bool = True
    lost_contact_time: float = 0.1
    early_success: bool = True
    early_success_time: float = 0.03
    early_success_margin: float = 0.5
    settle_rest_speed: float = 0.01
    max_steps_per_grasp: int = 20_000
    max_seconds_per_grasp: float = 60.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name not in FIELD_RANGES:
                raise AssertionError(f"Protocol.{f.name}: no entry in FIELD_RANGES")
            object.__setattr__(self, f.name, _convert(f.name, FIELD_RANGES[f.name], getattr(self, f.name)))
        if (self.object_density is None) == (self.object_mass is None):
            raise UsageError("protocol fields object_density, object_mass: give exactly one (the other None), got "
                             f"{self.object_density!r} and {self.object_mass!r}")
        if self.close_time > self.settle_time:
            raise UsageError(f"protocol field close_time: expected <= settle_time ({self.settle_time:g} s), "
                             f"got {self.close_time!r}")
        if self.planned_steps > self.max_steps_per_grasp:
            raise UsageError(
                f"protocol field max_steps_per_grasp: the protocol plans {self.planned_steps} steps per grasp "
                f"({self.settle_steps} settle + 6 x {self.hold_steps} hold at timestep {self.timestep:g} s), "
                f"more than max_steps_per_grasp={self.max_steps_per_grasp}; raise max_steps_per_grasp "
                f"(or the timestep, or shorten settle_time/hold_time)")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict (tuples become lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Protocol":
        """Inverse of :meth:`to_dict` (lists become tuples again); unknown keys raise."""
        _check_fields(d)
        return cls(**d)

    def replace(self, **overrides: Any) -> "Protocol":
        """A copy with ``overrides``; an unknown field raises with suggestions."""
        _check_fields(overrides)
        return dataclasses.replace(self, **overrides)

    @property
    def settle_steps(self) -> int:
        return max(1, round(self.settle_time / self.timestep))

    @property
    def hold_steps(self) -> int:
        return max(1, round(self.hold_time / self.timestep))

    @property
    def rest_steps(self) -> int:
        """Steps of rest that end a held direction (early success) or the settle."""
        return max(1, round(self.early_success_time / self.timestep))

    @property
    def planned_steps(self) -> int:
        """Steps of one full-length grasp: the settle plus six holds."""
        return self.settle_steps + 6 * self.hold_steps


_missing = {f.name for f in dataclasses.fields(Protocol)} ^ set(FIELD_RANGES)
if _missing:  # a field without a range, or a range without a field
    raise AssertionError(f"FIELD_RANGES and Protocol's fields differ: {sorted(_missing)}")
del _missing
if Protocol.__doc__:  # None under python -OO
    Protocol.__doc__ += "\n    Ranges:\n" + "".join(f"        {k}: {_expected(r)}\n"
                                                    for k, r in FIELD_RANGES.items())


PRESETS: dict[str, Protocol] = {
    "dexgraspnet": Protocol(),
    # DexGraspBench's evaluator (its main branch: src/task/eval_func/{base,fc_mocap}.py,
    # src/util/hand_util.py, config/task/eval.yaml, its ShadowHand XML), parameter by parameter;
    # grasp-by-grasp agreement with it in sim_eval/physics/README.md
    "dexgraspbench": Protocol(
        name="dexgraspbench", hand="menagerie", closing="pregrasp_squeeze", friction=0.6,
        torsional_friction=0.02, joint_limits="simulated", kp=5.0, force_limit=3.0,
        hand_solref=(0.005, 1.0), hand_solimp=(0.5, 0.99, 0.0001), timestep=0.004,
        impratio=10.0, noslip_iterations=2, object_density=None, object_mass=0.1,
        close_time=0.8, settle_time=0.8, hold_time=2.0, load_per_kg=10.0,
        max_displacement=0.05, reference_pose="start", require_contact=False,
        penetration_gate=None, contact_gate=0.01, check_every=50, early_success=False,
        settle_rest_speed=0.0, squeeze_points=1024, squeeze_sampling="random",
    ),
}


def _check_fields(overrides: Mapping[str, Any]) -> None:
    known = [f.name for f in dataclasses.fields(Protocol)]
    for k in overrides:
        if k not in known:
            hint = difflib.get_close_matches(k, known, n=3)
            raise UnknownProtocolFieldError(f"unknown protocol parameter {k!r}"
                            + (f"; did you mean {', '.join(hint)}?" if hint else "")
                            + f" Available: {', '.join(known)}")


def get_protocol(name: str = "dexgraspnet", /, **overrides: Any) -> Protocol:
    """The preset ``name`` with ``overrides`` applied (``name`` is kept: an override of
    it is refused, the preset is what names a protocol)."""
    if "name" in overrides:
        raise UnknownProtocolFieldError(f"protocol field name: the preset's name ({name!r}), not a parameter to "
                                        f"override (got name={overrides['name']!r}); choose the preset instead, "
                                        f"one of {', '.join(PRESETS)}")
    if name not in PRESETS:
        hint = difflib.get_close_matches(name, PRESETS, n=1)
        raise UnknownProtocolError(f"unknown protocol {name!r}"
                                   + (f"; did you mean {hint[0]!r}?" if hint else "")
                                   + f" Available: {', '.join(PRESETS)}")
    return PRESETS[name].replace(**overrides)
