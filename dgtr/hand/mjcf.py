"""The palm-rooted ShadowHand MJCF, built from the copy inside ``gymnasium-robotics``.

Source: OpenAI's ShadowHand (``gymnasium_robotics/envs/assets/hand/robot.xml``,
``shared.xml``, ``shared_asset.xml`` and ``../stls/hand/*.stl``; MIT-licensed assets,
see the ``LICENSE.md`` beside them). The files are located with importlib resources and
never copied into this repository.

Every change made to the model, and why (DexGraspNet's root frame is the palm):

1. The root is the ``robot0:palm`` body, placed at the world origin with identity
   orientation; ``robot0:hand mount``, ``robot0:forearm``, ``robot0:wrist`` and the wrist
   joints ``WRJ1``/``WRJ0`` are dropped.
2. The palm gets ``childclass="robot0:asset_class"``, which it used to inherit from
   the forearm: without it the finger joints lose armature, damping, joint margin and
   the geoms their friction.
3. All tendons are dropped. The J1/J0 coupling tendons (limited to +-1 mm) contradict
   most dataset grasps, which set the two joints independently (DexGraspNet treats all
   22 joints as independent). The other tendons only duplicate joint limits.
4. The two 1 mm marker boxes ``V_thbase`` and ``V_thhub`` become visual-only
   (``contype = conaffinity = 0``); by default they would collide.
5. The wrist actuators, the explicit ``<contact><pair>`` list (it concerns the hand
   against itself; the physics scene defines its own filtering) and the sensors are
   dropped. Each of the 22 joints gets one position actuator, in joint order, with the
   MJCF's ``kp`` and torque limit (``forcerange``); the four distal ``J0`` joints, which
   the original drives only through the J1 tendon, copy their finger's J1 actuator.
   Gains are the scene's business and are overridden there.
6. Mesh paths are made absolute, so the XML string loads from anywhere.

The joint order of the compiled model is DexGraspNet's order:
``FFJ3..FFJ0, MFJ3..MFJ0, RFJ3..RFJ0, LFJ4..LFJ0, THJ4..THJ0`` (see
:data:`dgtr.hand.joints.JOINT_NAMES`); a test pins it.
"""
from __future__ import annotations

import copy
import functools
import importlib.util
import xml.etree.ElementTree as ET
from pathlib import Path

__all__ = ["asset_dir", "mesh_dir", "palm_rooted_xml"]


def asset_dir() -> Path:
    """Folder holding ``robot.xml`` of the OpenAI ShadowHand inside gymnasium-robotics."""
    # find_spec locates the package without importing it (its import prints warnings
    # and pulls in gymnasium).
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(
            "The ShadowHand model ships inside the 'gymnasium-robotics' wheel; "
            "install it with `pip install gymnasium-robotics`."
        )
    path = Path(list(spec.submodule_search_locations)[0]) / "envs" / "assets" / "hand"
    if not (path / "robot.xml").is_file():
        raise FileNotFoundError(f"ShadowHand MJCF not found at {path / 'robot.xml'}")
    return path


def mesh_dir() -> Path:
    """Folder of the ShadowHand STL meshes."""
    return (asset_dir() / ".." / "stls" / "hand").resolve()


_DROPPED_MESHES = ("robot0:forearm", "robot0:forearm_cvx", "robot0:wrist")


def _read(name: str) -> ET.Element:
    return ET.parse(asset_dir() / name).getroot()


@functools.lru_cache(maxsize=None)
def palm_rooted_xml() -> str:
    """The palm-rooted hand as one self-contained MJCF string (see the module doc)."""
    shared = _read("shared.xml")
    shared_asset = _read("shared_asset.xml")
    robot = _read("robot.xml")

    palm = next(b for b in robot.iter("body") if b.get("name") == "robot0:palm")
    palm = copy.deepcopy(palm)
    for joint in list(palm.findall("joint")):  # WRJ0 sits on the palm itself
        palm.remove(joint)
    palm.set("pos", "0 0 0")
    palm.set("quat", "1 0 0 0")
    palm.set("childclass", "robot0:asset_class")
    for geom in palm.iter("geom"):
        if geom.get("name") in ("robot0:V_thbase", "robot0:V_thhub"):
            geom.set("contype", "0")
            geom.set("conaffinity", "0")

    mj = ET.Element("mujoco", model="shadowhand_palm_rooted")
    ET.SubElement(mj, "compiler", angle="radian", coordinate="local", meshdir=str(mesh_dir()))
    mj.append(copy.deepcopy(shared.find("default")))
    asset = ET.SubElement(mj, "asset")
    for child in shared_asset:
        keep = (child.tag == "mesh" and child.get("name") not in _DROPPED_MESHES) or (
            child.tag == "material" and child.get("name") in ("robot0:MatColl", "robot0:MatViz"))
        if keep:
            asset.append(copy.deepcopy(child))
    world = ET.SubElement(mj, "worldbody")
    world.append(palm)
    actuator = ET.SubElement(mj, "actuator")
    native = {a.get("joint"): a for a in shared.find("actuator")}
    for joint in palm.iter("joint"):  # document order = DexGraspNet order
        name = joint.get("name")
        src = native.get(name)
        if src is None:  # distal J0 of a finger: was driven through the J1 tendon
            src = native[name[:-1] + "1"]
        a = copy.deepcopy(src)
        a.attrib.pop("user", None)
        a.set("name", name.replace("robot0:", "robot0:A_"))
        a.set("joint", name)
        a.set("ctrlrange", joint.get("range"))
        actuator.append(a)
    return ET.tostring(mj, encoding="unicode")
