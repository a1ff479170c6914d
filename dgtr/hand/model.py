"""``HandModel``: the palm-rooted ShadowHand as batched, differentiable torch geometry.

Parse once (MJCF -> pytorch-kinematics chain + collision primitives + fixed point sets
in link frames), then every query is a pure batched kernel over grasps:

    hand = HandModel()
    T_obj_link = hand.link_poses(grasp)              # (B, L, 4, 4)
    p_obj = hand.surface_points(T_obj_link)          # (B, 1024, 3)
    sd = hand.signed_distance(T_obj_link, points)    # (B, P), positive inside the hand

``L = 17`` links carry collision geometry (:attr:`HandModel.link_names`): the palm,
the twelve finger phalanges, the little-finger metacarpal and the three thumb links.

Design choices, each documented where it matters:

- Contact candidates (DexGraspNet's 140): 10 per link on the 12 finger phalanges plus
  the thumb's middle and distal links, spread by farthest-point sampling over the
  palmar half of each capsule (finger links: local ``-y``; thumb: local ``-x``, the
  sides the joints flex towards).
- Penetration keypoints for self-penetration: points on each capsule's axis (two on
  proximal phalanges, one elsewhere) and four on the palm plane. Pairs on the same
  link or on a link and its nearest ancestor with geometry are excluded (they are
  always close by construction).
- The hand's signed distance is the maximum over primitives of each primitive's
  analytic signed distance (positive inside): exact outside the hand, and inside the
  depth within the deepest single primitive.
"""
from __future__ import annotations

import functools

import mujoco
import numpy as np
import pytorch_kinematics as pk
import pytorch_kinematics.mjcf as pk_mjcf
import torch
import trimesh

from dgtr.geometry.sampling import farthest_point_sampling
from dgtr.grasp import GraspBatch
from dgtr.hand.joints import JOINT_NAMES, NUM_JOINTS, joint_limits
from dgtr.hand.mjcf import palm_rooted_xml
from dgtr.hand.primitives import (CAPSULE, HandPrimitives, box_signed_distance,
                                  capsule_signed_distance, sample_primitive_surface)

__all__ = ["HandModel", "CONTACT_LINKS", "SELF_PENETRATION_THRESHOLD", "SURFACE_SAMPLINGS"]

# MuJoCo 4 reports joint types as plain ints; pytorch-kinematics' map is keyed by enums.
pk_mjcf.JOINT_TYPE_MAP = {int(mujoco.mjtJoint.mjJNT_HINGE): "revolute",
                          int(mujoco.mjtJoint.mjJNT_SLIDE): "prismatic"}

CONTACT_LINKS = tuple(
    [f"robot0:{f}{p}" for f in ("ff", "mf", "rf", "lf") for p in ("proximal", "middle", "distal")]
    + ["robot0:thmiddle", "robot0:thdistal"]
)
CONTACTS_PER_LINK = 10
SELF_PENETRATION_THRESHOLD = 0.02  # m, DexGraspNet


#: How :class:`HandModel` spreads its surface points (its ``surface_sampling``).
SURFACE_SAMPLINGS = ("random", "fps")


@functools.lru_cache(maxsize=1)
def _compiled_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(palm_rooted_xml())


class HandModel:
    """Batched ShadowHand kinematics and geometry (see module doc).

    Args:
        n_surface_points: points sampled on the collision primitives, area-proportional.
        surface_sampling: ``"random"`` (the default): per primitive, its area's share of
            the points (largest remainder), uniform at random on its surface. ``"fps"``:
            DexGraspNet's ``HandModel`` (the point set its Isaac validation squeezes with):
            per link, ``floor`` of its area's share (the remainder to the first link, the
            palm), spread by farthest-point sampling from 100 times as many uniform points
            on the link's primitives -- an even cover with no clumps or gaps.
        seed: seed for every sampled point set (surface points, contact candidates).
        device, dtype: where the tensors live; :meth:`to` moves them.
    """

    def __init__(self, *, n_surface_points: int = 1024, surface_sampling: str = "random", seed: int = 0,
                 device: torch.device | str | None = None, dtype: torch.dtype = torch.float32):
        model = _compiled_model()
        self.mj_model = model
        self.chain = pk.build_chain_from_mjcf(palm_rooted_xml())
        if tuple(self.chain.get_joint_parameter_names()) != JOINT_NAMES:
            raise RuntimeError("pytorch-kinematics joint order differs from DexGraspNet order")
        body_names = [model.body(b).name for b in range(model.nbody)]
        with_geom = {model.body(model.geom_bodyid[g]).name for g in range(model.ngeom)
                     if model.geom(g).name.startswith("robot0:C_")}
        self.link_names: tuple[str, ...] = tuple(n for n in body_names if n in with_geom)
        self.primitives = HandPrimitives.from_model(model, self.link_names)
        self._parent = self._geometric_parents(model, body_names)
        rng = np.random.default_rng(seed)
        if surface_sampling not in SURFACE_SAMPLINGS:
            raise ValueError(f"surface_sampling: expected one of {', '.join(SURFACE_SAMPLINGS)}, "
                             f"got {surface_sampling!r}")
        self.n_surface_points = n_surface_points
        self.surface_sampling = surface_sampling
        surf_pts, surf_link = (self._sample_surface_fps(n_surface_points, rng) if surface_sampling == "fps"
                               else self._sample_surface(n_surface_points, rng))
        cand_pts, cand_link = self._contact_candidates(rng)
        key_pts, key_link = self._penetration_keypoints()
        lo, hi = joint_limits(dtype=torch.float64)

        # Everything below is a tensor that `to()` moves.
        P = self.primitives
        self._t = dict(
            T_link_geom=torch.as_tensor(P.T_link_geom),
            geom_size=torch.as_tensor(P.size),
            surface_p_link=torch.as_tensor(surf_pts),
            candidate_p_link=torch.as_tensor(cand_pts),
            keypoint_p_link=torch.as_tensor(key_pts),
            joint_lower=lo, joint_upper=hi,
            # squared bounding-sphere radius of each primitive about its centre, 1 mm slack
            # (depth_inside's cull)
            geom_bound2=torch.as_tensor((np.where(P.kind == CAPSULE, P.size[:, 0] + P.size[:, 1],
                                                  np.linalg.norm(P.size, axis=1)) + 1e-3) ** 2),
        )
        self.geom_link = torch.as_tensor(P.link)  # (G,)
        self.geom_kind = torch.as_tensor(P.kind)  # (G,)
        self.surface_link = torch.as_tensor(surf_link)  # (N,)
        self.candidate_link = torch.as_tensor(cand_link)  # (140,)
        self.keypoint_link = torch.as_tensor(key_link)  # (K,)
        excl = np.array([[a == b or self._parent[a] == b or self._parent[b] == a
                          for b in key_link] for a in key_link])
        self.keypoint_pair_mask = torch.as_tensor(~excl)  # (K, K) True = pair counts
        self.device, self.dtype = torch.device("cpu"), torch.float64
        self.to(device=device, dtype=dtype)

    # ------------------------------------------------------------------ set-up helpers
    def _geometric_parents(self, model: mujoco.MjModel, body_names: list[str]) -> list[int]:
        """Per link: index of its nearest ancestor that has geometry (-1 for the palm)."""
        out = []
        for name in self.link_names:
            b = model.body_parentid[body_names.index(name)]
            while b > 0 and body_names[b] not in self.link_names:
                b = model.body_parentid[b]
            out.append(self.link_names.index(body_names[b]) if b > 0 else -1)
        return out

    def _to_link(self, g: int, p_geom: np.ndarray) -> np.ndarray:
        """Points ``(n, 3)`` in primitive ``g``'s frame -> its link's frame."""
        T = self.primitives.T_link_geom[g]
        return p_geom @ T[:3, :3].T + T[:3, 3]

    def _sample_surface(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        P = self.primitives
        area = P.areas()
        quota = n * area / area.sum()
        counts = np.floor(quota).astype(int)
        counts[np.argsort(-(quota - counts))[: n - counts.sum()]] += 1  # largest remainder
        pts, links = [], []
        for g in range(len(P)):
            p_geom = sample_primitive_surface(int(P.kind[g]), P.size[g], int(counts[g]), rng)
            pts.append(self._to_link(g, p_geom))
            links.append(np.full(counts[g], P.link[g]))
        return np.concatenate(pts), np.concatenate(links)

    def _sample_surface_fps(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        P = self.primitives
        area = P.areas()
        link_area = np.bincount(P.link, weights=area, minlength=len(self.link_names))
        counts = np.floor(n * link_area / link_area.sum()).astype(int)
        counts[0] += n - counts.sum()  # DexGraspNet: the remainder to the first link
        pts, links = [], []
        for li in range(len(self.link_names)):
            if counts[li] == 0:
                continue
            geoms = np.flatnonzero(P.link == li)
            quota = 100 * counts[li] * area[geoms] / area[geoms].sum()
            dense = []
            for g, m in zip(geoms, np.maximum(np.round(quota).astype(int), 1)):
                p_geom = sample_primitive_surface(int(P.kind[g]), P.size[g], int(m), rng)
                dense.append(self._to_link(g, p_geom))
            dense = np.concatenate(dense)
            pick = farthest_point_sampling(dense, int(counts[li]), seed=li).numpy()
            pts.append(dense[pick])
            links.append(np.full(counts[li], li))
        return np.concatenate(pts), np.concatenate(links)

    def _contact_candidates(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        P = self.primitives
        pts, links = [], []
        for name in CONTACT_LINKS:
            li = self.link_names.index(name)
            g = int(np.flatnonzero(P.link == li)[0])
            palmar = np.array([-1.0, 0, 0]) if "th" in name else np.array([0, -1.0, 0])
            dense = sample_primitive_surface(int(P.kind[g]), P.size[g], 4000, rng)
            radial = dense.copy()
            radial[:, 2] = 0
            keep = dense[(radial @ palmar) > 0.5 * P.size[g, 0]]  # within 60 deg of palmar
            pick = farthest_point_sampling(keep, CONTACTS_PER_LINK, seed=len(pts)).numpy()
            p_geom = keep[pick]
            pts.append(self._to_link(g, p_geom))
            links.append(np.full(CONTACTS_PER_LINK, li))
        return np.concatenate(pts), np.concatenate(links)

    def _penetration_keypoints(self) -> tuple[np.ndarray, np.ndarray]:
        P = self.primitives
        pts, links = [], []
        for g in range(len(P)):
            T = P.T_link_geom[g]
            if P.kind[g] == CAPSULE:
                h = P.size[g, 1]
                zs = (-h / 2, h / 2) if "proximal" in P.names[g] else (0.0,)
                local = np.array([[0.0, 0.0, z] for z in zs])
            elif P.names[g] == "robot0:C_palm0":  # the palm plate: a 2 x 2 grid on its mid-plane
                a, _, c = P.size[g]
                local = np.array([[sx * a / 2, 0.0, sz * c / 2] for sx in (-1, 1) for sz in (-1, 1)])
            else:
                continue
            pts.append(local @ T[:3, :3].T + T[:3, 3])
            links.append(np.full(len(local), P.link[g]))
        return np.concatenate(pts), np.concatenate(links)

    # ------------------------------------------------------------------ device / dtype
    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "HandModel":
        """Move every tensor (and the kinematic chain); returns ``self``."""
        device = torch.device(device) if device is not None else self.device
        dtype = dtype or self.dtype
        self._t = {k: v.to(device=device, dtype=dtype) for k, v in self._t.items()}
        for name in ("geom_link", "geom_kind", "surface_link", "candidate_link", "keypoint_link",
                     "keypoint_pair_mask"):
            setattr(self, name, getattr(self, name).to(device))
        self.chain = self.chain.to(dtype=dtype, device=device)
        self.device, self.dtype = device, dtype
        return self

    @property
    def num_links(self) -> int:
        return len(self.link_names)

    # ------------------------------------------------------------------ kinematics
    def forward_kinematics(self, joints: torch.Tensor) -> torch.Tensor:
        """``joints (B, 22)`` -> ``T_palm_link (B, L, 4, 4)`` for :attr:`link_names`."""
        if joints.ndim != 2 or joints.shape[1] != NUM_JOINTS:
            raise ValueError(f"joints: expected shape (B, {NUM_JOINTS}), got {tuple(joints.shape)}")
        joints = joints.to(device=self.device, dtype=self.dtype)
        frames = self.chain.forward_kinematics(joints)
        return torch.stack([frames[n].get_matrix() for n in self.link_names], dim=1)

    def link_poses(self, grasp: GraspBatch) -> torch.Tensor:
        """``grasp`` -> ``T_obj_link (B, L, 4, 4)``."""
        grasp = grasp.to(device=self.device, dtype=self.dtype)
        return grasp.T_obj_palm[:, None] @ self.forward_kinematics(grasp.joints)

    # ------------------------------------------------------------------ point sets
    @staticmethod
    def _transform(T_obj_link: torch.Tensor, p_link: torch.Tensor, link: torch.Tensor) -> torch.Tensor:
        T = T_obj_link[:, link]  # (B, N, 4, 4)
        return (T[..., :3, :3] @ p_link[..., None]).squeeze(-1) + T[..., :3, 3]

    def surface_points(self, T_obj_link: torch.Tensor, index: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, N, 3)`` surface points (``N = n_surface_points``); link of each: :attr:`surface_link`.

        ``index (B, k)`` long: only those points of each hand, ``(B, k, 3)``.
        """
        if index is None:
            return self._transform(T_obj_link, self._t["surface_p_link"], self.surface_link)
        batch = torch.arange(len(index), device=index.device)[:, None].expand_as(index)
        return self.surface_point_pairs(T_obj_link, batch, index)

    def surface_point_pairs(self, T_obj_link: torch.Tensor, batch: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """Surface point ``index`` of hand ``batch`` (long tensors of one shape ``S``) ->
        ``(*S, 3)`` in the object frame."""
        p = self._t["surface_p_link"][index]  # (*S, 3)
        T = T_obj_link[batch, self.surface_link[index]]  # (*S, 4, 4)
        return (T[..., :3, :3] @ p[..., None]).squeeze(-1) + T[..., :3, 3]

    def contact_candidates(self, T_obj_link: torch.Tensor) -> torch.Tensor:
        """``(B, 140, 3)``; link of each: :attr:`candidate_link`."""
        return self._transform(T_obj_link, self._t["candidate_p_link"], self.candidate_link)

    def penetration_keypoints(self, T_obj_link: torch.Tensor) -> torch.Tensor:
        """``(B, K, 3)``; link of each: :attr:`keypoint_link`."""
        return self._transform(T_obj_link, self._t["keypoint_p_link"], self.keypoint_link)

    # ------------------------------------------------------------------ distances and energies
    def primitive_signed_distance(self, T_obj_link: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """``points (B, P, 3)`` object frame -> ``(B, P, G)`` per primitive, positive inside."""
        if points.ndim != 3 or points.shape[-1] != 3 or points.shape[0] != T_obj_link.shape[0]:
            raise ValueError(f"points: expected shape ({T_obj_link.shape[0]}, P, 3), got {tuple(points.shape)}")
        T_obj_geom = self.primitive_poses(T_obj_link)  # (B, G, 4, 4)
        R, t = T_obj_geom[..., :3, :3], T_obj_geom[..., :3, 3]
        # p_geom = R^T (p - t): (B, G, P, 3)
        p_geom = torch.einsum("bgji,bgpj->bgpi", R, points[:, None] - t[:, :, None])
        size = self._t["geom_size"]  # (G, 3)
        sd_cap = capsule_signed_distance(p_geom, size[:, 0, None], size[:, 1, None])  # (B, G, P)
        sd_box = box_signed_distance(p_geom, size[:, None, :])
        sd = torch.where((self.geom_kind == CAPSULE)[:, None], sd_cap, sd_box)
        return sd.transpose(1, 2)

    def signed_distance(self, T_obj_link: torch.Tensor, points: torch.Tensor, *,
                        per_link: bool = False) -> torch.Tensor:
        """``points (B, P, 3)`` -> ``(B, P)`` signed distance to the hand (positive inside),
        or ``(B, P, L)`` per link with ``per_link=True``."""
        sd = self.primitive_signed_distance(T_obj_link, points)  # (B, P, G)
        if not per_link:
            return sd.amax(dim=-1)
        out = sd.new_full(sd.shape[:2] + (self.num_links,), -torch.inf)
        return out.scatter_reduce(2, self.geom_link.expand(sd.shape), sd, reduce="amax")

    def depth_inside(self, T_obj_link: torch.Tensor, points: torch.Tensor, *,
                     return_primitive: bool = False) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """``points (B, P, 3)`` -> ``(B, P)`` ``relu(signed_distance)``: the exact depth of each
        point inside the hand, 0 outside; gradient-free. ``return_primitive``: also the
        index ``(B, P)`` long of the primitive it is deepest in (-1 outside).

        A point inside a primitive lies within that primitive's bounding sphere (a capsule's
        ``radius + half_length``, a box's half diagonal, about its centre), so only the
        (point, primitive) pairs within those spheres are evaluated exactly; the sphere test
        is one batched GEMM. Mid-synthesis about 1% of the pairs pass it (64 hands, 1,024
        points of a mug: ``bench perf synth``). Equal to
        ``signed_distance(...).clamp_min(0)`` (a test). The sphere test has 1 mm of slack
        on each radius, far above float32 rounding of the GEMM at hand scale; it assumes
        full-precision float32 matmuls (PyTorch's default; TF32 would need more slack).
        On CUDA, ties between primitives resolve nondeterministically.
        """
        if points.ndim != 3 or points.shape[-1] != 3 or points.shape[0] != T_obj_link.shape[0]:
            raise ValueError(f"points: expected shape ({T_obj_link.shape[0]}, P, 3), got {tuple(points.shape)}")
        with torch.no_grad():
            T_obj_geom = self.primitive_poses(T_obj_link)  # (B, G, 4, 4)
            b, p, g = self.pairs_within(T_obj_geom, points, self._t["geom_bound2"])
            out = points.new_zeros(points.shape[:2])
            prim = torch.full(points.shape[:2], -1, dtype=torch.long, device=points.device)
            if len(b):
                sd = self.primitive_pair_signed_distance(T_obj_geom[b, g], points[b, p], g)
                flat = b * points.shape[1] + p
                out.view(-1).scatter_reduce_(0, flat, sd.clamp_min(0), reduce="amax")
                if return_primitive:
                    best = (sd > 0) & (sd == out.view(-1)[flat])
                    prim.view(-1)[flat[best]] = g[best]
        return (out, prim) if return_primitive else out

    @staticmethod
    def pairs_within(T_obj_geom: torch.Tensor, points: torch.Tensor,
                     reach2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``T_obj_geom (B, G, 4, 4)`` (:meth:`primitive_poses`), ``points (B, P, 3)``, ``reach2
        (G,)`` -> ``(b, p, g)`` long ``(M,)`` each: the (point, primitive) pairs with ``|p - t_g|^2
        < reach2_g`` (``t_g`` the primitive frame's origin), gradient-free, in one bmm of
        ``[p, |p|^2, 1] . [-2 t, 1, |t|^2 - reach2]``."""
        with torch.no_grad():
            t = T_obj_geom[..., :3, 3]  # (B, G, 3)
            pa = torch.cat([points, (points * points).sum(-1, keepdim=True),
                            points.new_ones(points.shape[:2] + (1,))], -1)  # (B, P, 5)
            ta = torch.cat([-2 * t, t.new_ones(t.shape[:2] + (1,)),
                            (t * t).sum(-1, keepdim=True) - reach2[:, None]], -1)  # (B, G, 5)
            return torch.nonzero(torch.bmm(pa, ta.transpose(1, 2)) < 0, as_tuple=True)

    def primitive_pair_signed_distance(self, T_obj_geom: torch.Tensor, points: torch.Tensor,
                                       geom: torch.Tensor) -> torch.Tensor:
        """``T_obj_geom (M, 4, 4)`` (rows of :meth:`primitive_poses`) of primitives ``geom (M,)``,
        ``points (M, 3)`` -> ``(M,)`` signed distance of each point to its primitive (positive
        inside), differentiable w.r.t. both."""
        R, t = T_obj_geom[:, :3, :3], T_obj_geom[:, :3, 3]
        q = (R.transpose(-1, -2) @ (points - t)[..., None]).squeeze(-1)  # (M, 3) primitive frame
        size = self._t["geom_size"][geom]  # (M, 3)
        return torch.where(self.geom_kind[geom] == CAPSULE, capsule_signed_distance(q, size[:, 0], size[:, 1]),
                           box_signed_distance(q, size))

    def primitive_poses(self, T_obj_link: torch.Tensor) -> torch.Tensor:
        """``T_obj_link (B, L, 4, 4)`` -> ``(B, G, 4, 4)``: each collision primitive's frame in
        the object frame (the frame :meth:`primitive_pair_signed_distance` takes)."""
        return T_obj_link[:, self.geom_link] @ self._t["T_link_geom"]

    @property
    def bounding_radii(self) -> torch.Tensor:
        """``(G,)``: each primitive's bounding-sphere radius about its frame's origin, with
        :meth:`depth_inside`'s 1 mm slack."""
        return self._t["geom_bound2"].sqrt()

    def deepest_per_link(self, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per link, the surface point with the largest value (e.g. the object's signed
        distance, positive inside: the point deepest in, or nearest to, the object).

        Args:
            values: ``(B, N)`` one value per hand surface point (``-inf`` = unknown).
        Returns:
            ``index (B, L)`` long into the ``N`` points (the first maximum; a link
            whose values are all ``-inf`` gets its first point) and ``value (B, L)``.
        """
        B, N = values.shape
        link = self.surface_link.to(values.device).expand(B, N)  # (B, N)
        best = values.new_full((B, self.num_links), -torch.inf).scatter_reduce(1, link, values, reduce="amax")
        is_best = values == best.gather(1, link)  # (B, N)
        order = torch.arange(N, device=values.device).expand(B, N)
        first = torch.full((B, self.num_links), N, device=values.device, dtype=torch.long).scatter_reduce(
            1, link, torch.where(is_best, order, N), reduce="amin")  # (B, L)
        return first.clamp_max(N - 1), best

    def self_penetration_energy(self, T_obj_link: torch.Tensor) -> torch.Tensor:
        """``(B,)``: ``sum relu(0.02 - |k_i - k_j|)`` over counted keypoint pairs (each pair once)."""
        k = self.penetration_keypoints(T_obj_link)  # (B, K, 3)
        d = torch.cdist(k, k)
        e = (SELF_PENETRATION_THRESHOLD - d).clamp_min(0) * self.keypoint_pair_mask
        return e.sum(dim=(1, 2)) / 2

    def joint_limit_energy(self, joints: torch.Tensor) -> torch.Tensor:
        """``joints (B, 22)`` -> ``(B,)``: summed violation of the limits, radians."""
        lo, hi = self._t["joint_lower"], self._t["joint_upper"]
        return ((lo - joints).clamp_min(0) + (joints - hi).clamp_min(0)).sum(-1)

    # ------------------------------------------------------------------ rendering
    def visual_mesh(self, T_obj_link_single: torch.Tensor) -> trimesh.Trimesh:
        """One hand's visual STL meshes posed by ``T_obj_link_single (L', 4, 4)`` over all
        bodies of :attr:`mj_model` (use :meth:`all_body_poses`), as one trimesh."""
        m = self.mj_model
        T_all = T_obj_link_single.detach().cpu().double().numpy()
        parts = []
        for g in range(m.ngeom):
            if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
                continue
            mid = m.geom_dataid[g]
            v0, nv = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            f0, nf = m.mesh_faceadr[mid], m.mesh_facenum[mid]
            mat = np.zeros(9)
            mujoco.mju_quat2Mat(mat, m.geom_quat[g])
            v = m.mesh_vert[v0:v0 + nv] @ mat.reshape(3, 3).T + m.geom_pos[g]
            T = T_all[m.geom_bodyid[g] - 1]
            parts.append(trimesh.Trimesh(v @ T[:3, :3].T + T[:3, 3], m.mesh_face[f0:f0 + nf], process=False))
        return trimesh.util.concatenate(parts)

    def all_body_poses(self, grasp: GraspBatch) -> torch.Tensor:
        """``(B, nbody - 1, 4, 4)``: every MJCF body (palm first), for :meth:`visual_mesh`."""
        grasp = grasp.to(device=self.device, dtype=self.dtype)
        frames = self.chain.forward_kinematics(grasp.joints)
        names = [self.mj_model.body(b).name for b in range(1, self.mj_model.nbody)]
        return grasp.T_obj_palm[:, None] @ torch.stack([frames[n].get_matrix() for n in names], dim=1)

