"""DexGraspBench's ShadowHand: MuJoCo Menagerie's E3M5 right hand, palm-rooted (``hand = "menagerie"``).

DexGraspBench simulates its own ShadowHand, not DexGraspNet's (the OpenAI model of
:mod:`dgtr.hand.mjcf`): Menagerie's, with mesh fingertips, knuckle cylinders and an
eight-box palm. ``--protocol dexgraspbench`` simulates that hand, so that its verdicts can
agree with DexGraspBench's evaluator grasp by grasp.

Source: Menagerie's ``shadow_hand`` as PyPI's ``mujoco-mjx`` 3.1.3 wheel ships it
(``mujoco/mjx/test_data/shadow_hand``, Apache-2.0; the wheel is downloaded once, never
installed, and the files are never copied into this repository):

    bench assets fetch      # scripts/setup.sh runs it; `bench assets where` says where it looks

puts it under :func:`asset_dir`: ``share/dgtr-bench/menagerie_shadow_hand`` inside the
Python environment (the virtual environment ``scripts/setup.sh`` makes), like an installed
package's data; ``$DGTR_MENAGERIE_SHADOW_HAND`` points at any other copy of Menagerie's
``shadow_hand``. Its
collision geometry (palm boxes, capsules, cylinders, spheres and the two distal meshes) is
Menagerie's own; the MJX copy only changed the options, the collision filter bits (which
turned the knuckle cylinders off) and the actuators, all of which are replaced below.

Every change, as DexGraspBench makes it (its ``assets/hand/README.md`` and hand XML):

1. The forearm and the wrist are removed (with the wrist joints and actuators); the root is
   the ``rh_palm`` body at the world origin. Its frame is DexGraspNet's palm frame: every
   finger body sits where DexGraspNet's does at the same joints (within 0.01 mm; the little
   finger's 1.8 mm and the thumb's 0.4 mm are the two hands' own link lengths), checked by
   ``tests/test_menagerie_hand.py``.
2. Contacts excluded between the neighbours that touch by construction
   (:data:`EXCLUDED`), beyond MuJoCo's parent-child filter.
3. Each finger's two distal joints (J2, J1) are coupled: one position actuator on the fixed
   tendon ``J1 + J2``, as on the real hand; 18 actuators in all.
4. Every actuator's ``kp`` and torque limit come from the protocol (DexGraspBench: 5 and
   3 N m), no control range (the targets are not clamped; the joint ranges stay).
5. Joints: damping 0.05, armature 0.0002 (Menagerie's) and dry friction 0.01 N m (Menagerie's,
   which the MJX copy dropped); a protocol's ``joint_*`` fields override them.

:func:`joint_map` maps DexGraspNet's 22 joints onto these: the same order with each finger's
joints numbered from 1, and the first and middle fingers' abduction and the thumb's two
distal joints turned about opposite axes (their signs flip).
"""
from __future__ import annotations

import copy
import functools
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np

from dgtr.errors import UsageError

__all__ = ["asset_dir", "present", "fetch", "menagerie_xml", "joint_map", "in_dexgraspnet_order", "ctrl_map", "MENAGERIE_JOINTS", "EXCLUDED",
           "FLIPPED", "ROOT_BELOW_PALM"]

WHEEL = "mujoco-mjx==3.1.3"
_WHEEL_DIR = "mujoco/mjx/test_data/shadow_hand/"
#: sha256 of the files read (right_hand.xml and the meshes it names), as the wheel ships them
SHA256 = {
    "right_hand.xml": "16728024757c2d5b3c9353fd4edad50e7b4ec2c04962e4cd466a1317031d5d35",
    "assets/f_distal_pst.obj": "350fcd33bc8ead915c0f646c8303d6b7554ad50ce546a128671d8d1fc75d5807",
    "assets/th_distal_pst.obj": "ca87b937114face76a91810f2ee60ea4fc217b57ffa9a7a7f166169a3ebf7da1",
}

#: Menagerie's 22 hand joints in model (and DexGraspNet's finger) order
MENAGERIE_JOINTS = ("rh_FFJ4", "rh_FFJ3", "rh_FFJ2", "rh_FFJ1", "rh_MFJ4", "rh_MFJ3", "rh_MFJ2", "rh_MFJ1",
                    "rh_RFJ4", "rh_RFJ3", "rh_RFJ2", "rh_RFJ1", "rh_LFJ5", "rh_LFJ4", "rh_LFJ3", "rh_LFJ2",
                    "rh_LFJ1", "rh_THJ5", "rh_THJ4", "rh_THJ3", "rh_THJ2", "rh_THJ1")
#: DexGraspNet joints whose Menagerie counterpart turns about the opposite axis
FLIPPED = ("robot0:FFJ3", "robot0:MFJ3", "robot0:THJ1", "robot0:THJ0")
#: DexGraspBench's excluded contact pairs (beyond MuJoCo's parent-child filter)
EXCLUDED = (("rh_thproximal", "rh_thmiddle"), ("rh_palm", "rh_ffproximal"), ("rh_palm", "rh_mfproximal"),
            ("rh_palm", "rh_rfproximal"), ("rh_lfmetacarpal", "rh_lfproximal"), ("rh_ffknuckle", "rh_mfknuckle"),
            ("rh_mfknuckle", "rh_rfknuckle"))
#: m: Menagerie's hand root (the body DexGraspBench welds to its mocap) lies this far below
#: ``rh_palm`` along the palm's z
ROOT_BELOW_PALM = 0.034
_COUPLED = ("FF", "MF", "RF", "LF")  # fingers whose J2 and J1 share one actuator
_FRICTIONLOSS = 0.01


def asset_dir() -> Path:
    """The folder holding Menagerie's ``right_hand.xml`` and ``assets/``."""
    env = os.environ.get("DGTR_MENAGERIE_SHADOW_HAND")
    if env:
        return Path(env)
    return Path(sys.prefix) / "share" / "dgtr-bench" / "menagerie_shadow_hand"


def present(folder: Path | None = None) -> bool:
    """Whether ``folder`` (default :func:`asset_dir`) holds the files read."""
    folder = Path(folder) if folder is not None else asset_dir()
    return all((folder / n).is_file() for n in SHA256)


def _check(folder: Path) -> None:
    missing = [n for n in SHA256 if not (folder / n).is_file()]
    if missing:
        raise UsageError(
            f"DexGraspBench's ShadowHand (MuJoCo Menagerie's) is not at {folder} (missing {', '.join(missing)}); "
            f"the dexgraspbench protocol simulates it. Fetch it once with `bench assets fetch` (downloads the "
            f"{WHEEL} wheel from PyPI, 6 MB; scripts/setup.sh runs it) or set DGTR_MENAGERIE_SHADOW_HAND to a copy "
            f"of Menagerie's shadow_hand folder")


def fetch(dest: Path | None = None) -> Path:
    """Download the ``mujoco-mjx`` wheel (no install, no dependencies) and unpack its
    ShadowHand into ``dest`` (default :func:`asset_dir`); checks every file's sha256."""
    dest = Path(dest) if dest is not None else asset_dir()
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", WHEEL, "-d", tmp],
                       check=True)
        wheel = next(Path(tmp).glob("*.whl"))
        with zipfile.ZipFile(wheel) as z:
            names = [n for n in z.namelist() if n.startswith(_WHEEL_DIR) and not n.endswith("/")]
            staged = Path(tmp) / "hand"
            for n in names:
                out = staged / n[len(_WHEEL_DIR):]
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_bytes(z.read(n))
        for rel, digest in SHA256.items():
            got = hashlib.sha256((staged / rel).read_bytes()).hexdigest()
            if got != digest:
                raise RuntimeError(f"{WHEEL}: {rel} has sha256 {got}, expected {digest}")
        shutil.copytree(staged, dest, dirs_exist_ok=True)
    return dest


@functools.lru_cache(maxsize=None)
def menagerie_xml(folder: str | None = None) -> str:
    """The palm-rooted Menagerie hand as one self-contained MJCF string (see the module doc).
    Raises :class:`~dgtr.errors.UsageError` saying how to fetch it when it is absent."""
    root = Path(folder) if folder is not None else asset_dir()
    _check(root)
    src = ET.parse(root / "right_hand.xml").getroot()
    palm = copy.deepcopy(next(b for b in src.iter("body") if b.get("name") == "rh_palm"))
    for joint in list(palm.findall("joint")):  # the wrist's WRJ1 sits on the palm itself
        palm.remove(joint)
    palm.set("pos", "0 0 0")
    palm.set("childclass", "right_hand")  # inherited from the dropped forearm
    # The MJX copy's collision filter (contype/conaffinity on the class and per geom) turned
    # some collision geoms off (contype and conaffinity both 0), the four knuckle cylinders
    # among them; Menagerie's hand and DexGraspBench's collide with all of them. Without the
    # per-geom overrides every non-visual geom keeps its class's nonzero conaffinity, so the
    # scene sees it as a collision geom and sets the bits.
    for geom in palm.iter("geom"):
        if geom.get("class") != "plastic_visual":
            geom.attrib.pop("contype", None)
            geom.attrib.pop("conaffinity", None)

    mj = ET.Element("mujoco", model="menagerie_shadow_hand_palm_rooted")
    ET.SubElement(mj, "compiler", angle="radian", autolimits="true", meshdir=str((root / "assets").resolve()))
    default = copy.deepcopy(src.find("default"))
    hand_class = default.find("default")  # class right_hand
    hand_class.find("joint").set("frictionloss", str(_FRICTIONLOSS))
    for pos in default.iter("position"):  # ranges and gains are the protocol's
        for k in ("ctrlrange", "kp", "forcerange"):
            pos.attrib.pop(k, None)
    mj.append(default)
    asset = copy.deepcopy(src.find("asset"))
    used = {g.get("mesh") for g in palm.iter("geom") if g.get("mesh")}
    for child in list(asset):
        if child.tag == "mesh" and Path(child.get("file")).stem not in used:
            asset.remove(child)
    mj.append(asset)
    ET.SubElement(mj, "worldbody").append(palm)
    contact = ET.SubElement(mj, "contact")
    for a, b in EXCLUDED:
        ET.SubElement(contact, "exclude", body1=a, body2=b)
    tendon = ET.SubElement(mj, "tendon")
    for f in _COUPLED:
        fixed = ET.SubElement(tendon, "fixed", name=f"rh_{f}J0")
        ET.SubElement(fixed, "joint", joint=f"rh_{f}J2", coef="1")
        ET.SubElement(fixed, "joint", joint=f"rh_{f}J1", coef="1")
    actuator = ET.SubElement(mj, "actuator")
    for target, cls, is_tendon in _actuators(src):
        attrs = {"name": f"rh_A_{target[3:]}", "class": cls, ("tendon" if is_tendon else "joint"): target}
        ET.SubElement(actuator, "position", **attrs)
    return ET.tostring(mj, encoding="unicode")


def _actuators(src: ET.Element) -> list[tuple[str, str, bool]]:
    """``(joint or tendon name, default class, is_tendon)`` per actuator, in joint order."""
    classes = {j.get("name"): j.get("class") for j in src.iter("joint")}
    out = []
    for name in MENAGERIE_JOINTS:
        f, k = name[3:5], int(name[-1])
        if f in _COUPLED and k == 1:
            continue  # J1 is driven through the tendon, listed at J2
        if f in _COUPLED and k == 2:
            out.append((f"rh_{f}J0", classes[name], True))
        else:
            out.append((name, classes[name], False))
    return out


def _menagerie_name(dexgraspnet_joint: str) -> str:
    n = dexgraspnet_joint.split(":")[1]
    return f"rh_{n[:2]}J{int(n[3:]) + 1}"


def joint_map() -> tuple[np.ndarray, np.ndarray]:
    """``(perm (22,), sign (22,))``: Menagerie joint ``MENAGERIE_JOINTS[k]`` is
    ``sign[k] * q[perm[k]]`` of DexGraspNet's joints ``q``."""
    from dgtr.hand.joints import JOINT_NAMES
    names = [_menagerie_name(n) for n in JOINT_NAMES]
    perm = np.array([names.index(m) for m in MENAGERIE_JOINTS])
    sign = np.array([-1.0 if JOINT_NAMES[i] in FLIPPED else 1.0 for i in perm])
    return perm, sign


def in_dexgraspnet_order() -> tuple[list[str], np.ndarray]:
    """``(names, sign)``, both indexed by DexGraspNet's joints: the Menagerie joint each
    one is, and the sense it turns in (:func:`joint_map` read the other way)."""
    perm, sign = joint_map()
    names, out = [""] * len(perm), np.ones(len(perm))
    for k, i in enumerate(perm):
        names[i], out[i] = MENAGERIE_JOINTS[k], sign[k]
    return names, out


def ctrl_map() -> np.ndarray:
    """``(18, 22)``: the actuator targets (Menagerie's joints, the four J1 + J2 tendons) as a
    linear map of DexGraspNet's 22 target joints."""
    perm, sign = joint_map()
    col = {m: (perm[k], sign[k]) for k, m in enumerate(MENAGERIE_JOINTS)}
    rows = []
    for name in MENAGERIE_JOINTS:
        f, k = name[3:5], int(name[-1])
        if f in _COUPLED and k == 1:
            continue
        r = np.zeros(22)
        parts = (f"rh_{f}J2", f"rh_{f}J1") if f in _COUPLED and k == 2 else (name,)
        for p in parts:
            i, s = col[p]
            r[i] += s
        rows.append(r)
    return np.stack(rows)


