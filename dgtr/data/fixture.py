"""A tiny DexGraspNet-layout dataset generated on the spot, for demos and tests.

Not a benchmark: three primitive objects with hand poses that face them from a few
directions, palm 3 cm from the surface, fingers half closed. It exists so that the
quickstart runs where no real data is present; the bundled mini benchmark
(``mini:*``) replaces it.

    bench fixture OUT_DIR
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh

from dgtr.data.dexgraspnet import write_grasps, write_object
from dgtr.geometry.rotations import quaternion_to_matrix
from dgtr.grasp import GraspBatch
from dgtr.hand.joints import joint_limits
from dgtr.objects.mesh import normalize_dexgraspnet

__all__ = ["make_fixture"]


def _objects() -> dict[str, trimesh.Trimesh]:
    return {
        "fixture-box": trimesh.creation.box(extents=[1.0, 0.6, 0.4]),
        "fixture-cylinder": trimesh.creation.cylinder(radius=0.35, height=1.0, sections=48),
        "fixture-sphere": trimesh.creation.icosphere(subdivisions=3),
    }


def make_fixture(root: str | Path, *, grasps_per_object: int = 16, seed: int = 0) -> Path:
    """Write the fixture under ``root``; returns ``root``."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    lo, hi = joint_limits(dtype=torch.float64)
    for code, mesh in _objects().items():
        mesh, _, _ = normalize_dexgraspnet(mesh)
        write_object(root, code, [mesh.convex_hull])
        n = grasps_per_object
        scale = rng.choice([0.06, 0.08, 0.1, 0.12, 0.15], size=n)
        q = torch.as_tensor(rng.normal(size=(n, 4)))
        R = quaternion_to_matrix(q)  # (n, 3, 3) R_obj_palm
        # The palm faces its local -y (the fingers flex towards -y). Place the palm frame
        # 3 cm outside the bounding sphere, facing the centre, shifted 5 cm down its
        # local z so the palm's middle (not its base) is in front of the object.
        normal_obj = -R[:, :, 1]  # palm normal in the object frame
        radius = torch.as_tensor(np.linalg.norm(mesh.vertices, axis=1).max() * scale)
        t = -normal_obj * (radius + 0.03)[:, None] - R[:, :, 2] * 0.05
        joints = lo + 0.3 * (hi - lo)
        g = GraspBatch(t, R, joints.expand(n, 22).clone(), torch.as_tensor(scale))
        write_grasps(root, code, g)
    return root
