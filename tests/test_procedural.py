"""Procedural shapes: watertight, at their stated (normalised) size, deterministic per seed."""
import numpy as np
import pytest

from dgtr.objects.procedural import KINDS, make_shape, procedural_object


@pytest.mark.parametrize("kind", KINDS)
def test_watertight_and_normalised(kind):
    m = procedural_object(kind, seed=5)
    assert m.is_watertight and m.volume > 0.05
    assert np.linalg.norm(m.vertices, axis=1).max() == pytest.approx(1 / 1.03)
    assert np.allclose(m.bounds.mean(0), 0, atol=1e-9)
    # at DexGraspNet's middle scale the object spans household sizes (5-20 cm)
    span = (m.bounds[1] - m.bounds[0]).max() * 0.1
    assert 0.05 < span < 0.2


def test_deterministic_and_seed_dependent():
    a, b, c = make_shape("polytope", 1), make_shape("polytope", 1), make_shape("polytope", 2)
    assert np.array_equal(a.vertices, b.vertices) and not np.array_equal(a.vertices, c.vertices)


def test_non_convex_composites_are_not_convex():
    for kind in ("mug", "bowl", "lshape", "torus"):
        m = procedural_object(kind, seed=0)
        assert m.volume < 0.95 * m.convex_hull.volume, kind


def test_unknown_kind():
    with pytest.raises(ValueError, match="unknown shape 'blob'; available: box"):
        make_shape("blob", 0)
