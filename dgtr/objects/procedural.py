"""Procedural objects from a seed: primitives and non-convex composites.

``make_shape(kind, seed)`` returns a watertight mesh whose proportions are drawn from
the seed; :func:`procedural_object` normalises it the DexGraspNet way (bounding-box
centre at the origin, max vertex radius ``1 / 1.03``), so that a DexGraspNet scale
(0.06-0.15) gives household sizes: at scale 0.1 the object spans up to ~19 cm.

Kinds (:data:`KINDS`): box, cylinder, sphere, capsule, ellipsoid, cone, torus,
superquadric, polytope (random convex hull), mug (cylinder shell + handle), bowl
(hemispherical shell), lshape (two boxes). :data:`EXTRA_KINDS`, only in the bigger
training split: plate (flat disc), thinbox (book-like), hammer (handle + head).
"""
from __future__ import annotations

import numpy as np
import trimesh

from dgtr.objects.mesh import MeshError, normalize_dexgraspnet, repair_mesh

__all__ = ["KINDS", "EXTRA_KINDS", "ALL_KINDS", "make_shape", "procedural_object"]


def _box(r):
    return trimesh.creation.box(extents=r.uniform([0.4, 0.3, 0.2], [1.0, 0.8, 0.6]))


def _cylinder(r):
    return trimesh.creation.cylinder(radius=r.uniform(0.15, 0.45), height=r.uniform(0.5, 1.2), sections=48)


def _sphere(r):
    return trimesh.creation.icosphere(subdivisions=3, radius=1.0)


def _capsule(r):
    return trimesh.creation.capsule(height=r.uniform(0.4, 1.0), radius=r.uniform(0.15, 0.35), count=[24, 24])


def _ellipsoid(r):
    m = trimesh.creation.icosphere(subdivisions=3)
    m.apply_scale(r.uniform([0.5, 0.35, 0.25], [1.0, 0.8, 0.6]))
    return m


def _cone(r):
    return trimesh.creation.cone(radius=r.uniform(0.25, 0.5), height=r.uniform(0.5, 1.0), sections=48)


def _torus(r):
    major = r.uniform(0.5, 0.8)
    return trimesh.creation.torus(major_radius=major, minor_radius=r.uniform(0.15, 0.3) * major,
                                  major_sections=48, minor_sections=24)


def _superquadric(r):
    """|x/a|^(2/e) + |y/b|^(2/e) + |z/c|^(2/e) = 1, by radially projecting an icosphere."""
    m = trimesh.creation.icosphere(subdivisions=4)
    a = r.uniform([0.5, 0.4, 0.3], [1.0, 0.9, 0.8])
    e = r.uniform(0.3, 1.6)
    d = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    f = ((np.abs(d / a) ** (2 / e)).sum(1)) ** (-e / 2)  # ray length to the surface
    return trimesh.Trimesh(d * f[:, None], m.faces, process=True)


def _polytope(r):
    pts = r.normal(size=(r.integers(8, 24), 3)) * r.uniform([0.5, 0.4, 0.3], [1.0, 0.9, 0.8])
    return trimesh.Trimesh(pts).convex_hull


def _mug(r):
    radius, height = r.uniform(0.3, 0.45), r.uniform(0.7, 1.1)
    wall = r.uniform(0.05, 0.09)
    outer = trimesh.creation.cylinder(radius=radius, height=height, sections=48)
    inner = trimesh.creation.cylinder(radius=radius - wall, height=height, sections=48)
    inner.apply_translation([0, 0, wall])  # a floor of thickness `wall`
    body = outer.difference(inner)
    handle = trimesh.creation.torus(major_radius=0.25 * height, minor_radius=0.05 * height,
                                    major_sections=32, minor_sections=12)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([radius + 0.12 * height, 0, 0])
    return body.union(handle)


def _bowl(r):
    radius = 1.0
    wall = r.uniform(0.08, 0.15)
    outer = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=radius - wall)
    cut = trimesh.creation.box(extents=[3, 3, 3])
    cut.apply_translation([0, 0, 1.5 - r.uniform(0.0, 0.3)])
    return outer.difference(inner).difference(cut)


def _lshape(r):
    a = trimesh.creation.box(extents=r.uniform([0.6, 0.2, 0.2], [1.0, 0.4, 0.4]))
    b = trimesh.creation.box(extents=[a.extents[1], a.extents[1], r.uniform(0.5, 0.9)])
    b.apply_translation([-a.extents[0] / 2 + a.extents[1] / 2, 0, b.extents[2] / 2 - a.extents[2] / 2])
    return a.union(b)


def _plate(r):
    """A flat disc (a saucer, a coaster): thickness 5-12% of its diameter."""
    return trimesh.creation.cylinder(radius=1.0, height=r.uniform(0.1, 0.24), sections=64)


def _thinbox(r):
    """A book, a phone, a tablet: one extent 8-20% of the longest."""
    return trimesh.creation.box(extents=[1.0, r.uniform(0.5, 0.8), r.uniform(0.08, 0.2)])


def _hammer(r):
    """A handle (a long thin cylinder) with a box head across one end."""
    length, radius = r.uniform(1.4, 1.8), r.uniform(0.07, 0.12)
    handle = trimesh.creation.cylinder(radius=radius, height=length, sections=32)
    head = trimesh.creation.box(extents=[r.uniform(0.5, 0.8), r.uniform(0.18, 0.3), r.uniform(0.18, 0.3)])
    head.apply_translation([0, 0, length / 2 - head.extents[2] / 2])
    return handle.union(head)


_EXTRA_MAKERS = {"plate": _plate, "thinbox": _thinbox, "hammer": _hammer}

_MAKERS = {"box": _box, "cylinder": _cylinder, "sphere": _sphere, "capsule": _capsule,
           "ellipsoid": _ellipsoid, "cone": _cone, "torus": _torus, "superquadric": _superquadric,
           "polytope": _polytope, "mug": _mug, "bowl": _bowl, "lshape": _lshape}
KINDS = tuple(_MAKERS)
#: kinds added for the bigger training split (``mini:train-full``); not in :data:`KINDS`,
#: which fixes the mini benchmark's object list
EXTRA_KINDS = tuple(_EXTRA_MAKERS)
ALL_KINDS = KINDS + EXTRA_KINDS
_ALL_MAKERS = {**_MAKERS, **_EXTRA_MAKERS}


def make_shape(kind: str, seed: int) -> trimesh.Trimesh:
    """A watertight mesh of ``kind`` with proportions drawn from ``seed`` (not normalised)."""
    if kind not in _ALL_MAKERS:
        raise ValueError(f"kind: unknown shape {kind!r}; available: {', '.join(ALL_KINDS)}")
    rng = np.random.default_rng(seed)
    mesh = _ALL_MAKERS[kind](rng)
    # a random orientation, so that shapes do not all align with the axes
    mesh.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
    return repair_mesh(mesh, name=f"procedural {kind} seed {seed}")


def procedural_object(kind: str, seed: int) -> trimesh.Trimesh:
    """:func:`make_shape`, DexGraspNet-normalised."""
    mesh, _, _ = normalize_dexgraspnet(make_shape(kind, seed))
    if not mesh.is_watertight:  # normalisation only scales and shifts: this is a bug if hit
        raise MeshError(f"procedural {kind} seed {seed}: not watertight after normalising")
    return mesh
