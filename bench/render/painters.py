"""Two ways to draw one hand state beside its object: MuJoCo's offscreen renderer, or
trimesh meshes painted with matplotlib (no OpenGL needed).

    painter = MujocoPainter(scene, size=256)          # or MeshPainter(obj, scale=s, size=256)
    image = painter.draw(joints, T_palm_obj, camera)  # (size, size, 3) uint8

A *state* is what the hold-test scene holds: the 22 hand joints (rad, DexGraspNet order)
with the palm at the origin, and the object's pose ``T_palm_obj (4, 4)`` (so a grasp's
state is ``joints``, ``inv(T_obj_palm)``; a rollout's comes from the simulation's
``qpos``). The camera is in the palm frame too. Both painters colour the hand
:data:`HAND_RGB`, the object :data:`OBJECT_RGB` on :data:`BACKGROUND_RGB`, lit by a head
light; :class:`MujocoPainter` draws the hand's visual meshes and the object's convex
pieces from the scene's model, :class:`MeshPainter` the same hand meshes
(:meth:`dgtr.hand.model.HandModel.visual_mesh`) and the union of the pieces, as
depth-sorted triangles (painter's algorithm: no per-pixel depth, good enough for
non-interpenetrating surfaces; a penetrating grasp shows whichever face is nearer on average).
"""
from __future__ import annotations

import numpy as np

from bench.render.view import Camera

__all__ = ["MujocoPainter", "MeshPainter", "HAND_RGB", "OBJECT_RGB", "BACKGROUND_RGB", "hex_rgb"]

HAND_RGB = (0.86, 0.70, 0.55)
OBJECT_RGB = (0.30, 0.50, 0.75)
BACKGROUND_RGB = (0.96, 0.96, 0.96)
_AMBIENT, _DIFFUSE = 0.38, 0.62


def hex_rgb(colour: str) -> tuple[int, int, int]:
    """``"#1a9850"`` -> ``(26, 152, 80)``."""
    c = colour.lstrip("#")
    return tuple(int(c[i:i + 2], 16) for i in (0, 2, 4))


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(-1))
    return q


class MujocoPainter:
    """Draws states on a compiled hold-test scene (:class:`~sim_eval.physics.scene.HoldScene`).

    Recolours the scene's model (rgba only: the physics is unchanged) and keeps its own
    ``MjData``, so the scene's simulation state is never touched."""

    def __init__(self, scene, *, size: int) -> None:
        import mujoco

        m = scene.model
        m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), size)
        m.vis.global_.offheight = max(int(m.vis.global_.offheight), size)
        m.vis.headlight.ambient[:] = _AMBIENT
        m.vis.headlight.diffuse[:] = _DIFFUSE
        m.vis.headlight.specular[:] = 0.05
        m.geom_matid[:] = -1
        m.geom_rgba[:, :3] = HAND_RGB
        m.geom_rgba[scene.object_geoms, :3] = OBJECT_RGB
        m.geom_rgba[:, 3] = np.where(m.geom_rgba[:, 3] > 0, 1.0, 0.0)
        self.scene, self.size = scene, size
        self.data = mujoco.MjData(m)
        self.renderer = mujoco.Renderer(m, size, size)

    def draw_qpos(self, qpos: np.ndarray, camera: Camera) -> np.ndarray:
        """``qpos (nq,)`` of the scene's model -> ``(size, size, 3)`` uint8."""
        import mujoco

        m, d, r = self.scene.model, self.data, self.renderer
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        m.vis.global_.fovy = camera.fovy
        r.update_scene(d)
        right, up, forward = camera.basis
        for cam in r.scene.camera:
            cam.pos[:] = camera.eye
            cam.forward[:] = forward
            cam.up[:] = up
        for i in range(r.scene.nlight):  # update_scene placed the head light at its own camera
            light = r.scene.lights[i]
            if light.headlight:
                light.pos[:] = camera.eye
                light.dir[:] = forward
        rgb = r.render().copy()
        r.enable_segmentation_rendering()
        try:
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
        rgb[seg[..., 0] < 0] = np.round(np.array(BACKGROUND_RGB) * 255).astype(np.uint8)
        return rgb

    def draw(self, joints: np.ndarray, T_palm_obj: np.ndarray, camera: Camera) -> np.ndarray:
        """One state (module doc) -> ``(size, size, 3)`` uint8."""
        s = self.scene
        qpos = np.zeros(s.model.nq)
        qpos[s.hand_qpos_adr] = s.hand_qpos(joints)
        a = s.object_qpos_adr
        qpos[a:a + 3] = T_palm_obj[:3, 3]
        qpos[a + 3:a + 7] = _quat_wxyz(T_palm_obj[:3, :3])
        return self.draw_qpos(qpos, camera)

    def close(self) -> None:
        self.renderer.close()


class MeshPainter:
    """Draws states as meshes with matplotlib (no OpenGL): ``obj`` an
    :class:`~dgtr.objects.model.ObjectModel` at ``scale``."""

    def __init__(self, obj, *, scale: float, size: int, hand=None) -> None:
        from dgtr.hand.model import HandModel

        self.hand = hand if hand is not None else HandModel(n_surface_points=16)
        mesh = obj.mesh
        self.object_vertices = np.asarray(mesh.vertices, float) * scale  # (V, 3) object frame
        self.object_faces = np.asarray(mesh.faces)
        self.size = size

    def hand_mesh(self, joints: np.ndarray):
        """The hand's visual mesh at ``joints (22,)`` in the palm frame."""
        import torch
        from dgtr.grasp import GraspBatch

        j = torch.as_tensor(np.asarray(joints, float)[None], dtype=self.hand.dtype)
        g = GraspBatch(torch.zeros(1, 3, dtype=j.dtype), torch.eye(3, dtype=j.dtype)[None], j,
                       torch.ones(1, dtype=j.dtype))
        with torch.no_grad():
            return self.hand.visual_mesh(self.hand.all_body_poses(g)[0])

    def draw(self, joints: np.ndarray, T_palm_obj: np.ndarray, camera: Camera) -> np.ndarray:
        """One state (module doc) -> ``(size, size, 3)`` uint8."""
        h = self.hand_mesh(joints)
        ov = self.object_vertices @ T_palm_obj[:3, :3].T + T_palm_obj[:3, 3]
        return paint_triangles([(np.asarray(h.vertices), np.asarray(h.faces), HAND_RGB),
                                (ov, self.object_faces, OBJECT_RGB)], camera, size=self.size)

    def close(self) -> None:
        pass


def paint_triangles(meshes: list, camera: Camera, *, size: int) -> np.ndarray:
    """``meshes``: ``(vertices (V, 3), faces (F, 3), rgb)`` in the camera's frame ->
    ``(size, size, 3)`` uint8, back-to-front filled triangles, head-light Lambert shading."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    right, up, forward = camera.basis
    tan = np.tan(np.radians(camera.fovy) / 2)
    polys, colours, depths = [], [], []
    for v, f, rgb in meshes:
        rel = np.asarray(v, float) - camera.eye
        z = rel @ forward  # (V,) depth
        xy = np.stack([rel @ right, rel @ up], 1) / (np.maximum(z, 1e-6)[:, None] * tan)  # (V, 2) in [-1, 1]
        tri = np.asarray(v, float)[f]  # (F, 3, 3)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        shade = _AMBIENT + _DIFFUSE * np.abs(n @ forward)  # (F,) two-sided head light
        keep = (z[f] > 1e-3).all(1)
        polys.append(xy[f][keep])
        colours.append(np.clip(shade[keep, None] * np.asarray(rgb)[None], 0, 1))
        depths.append(z[f][keep].mean(1))
    polys, colours, depths = np.concatenate(polys), np.concatenate(colours), np.concatenate(depths)
    order = np.argsort(-depths)  # far first
    dpi = 100
    fig = Figure(figsize=(size / dpi, size / dpi), dpi=dpi, facecolor=BACKGROUND_RGB)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.set_axis_off()
    ax.set_facecolor(BACKGROUND_RGB)
    ax.add_collection(PolyCollection(polys[order], facecolors=colours[order], edgecolors=colours[order],
                                     linewidths=0.25, antialiaseds=False))
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
