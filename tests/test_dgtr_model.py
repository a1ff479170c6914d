"""DGTR's model: PointNet++ grouping against slow references, the output contract, heads'
ranges, determinism, config round trip, input checks, gradients. Small configs, CPU."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dgtr.errors import UsageError
from dgtr.geometry.rotations import quaternion_to_matrix
from dgtr.hand.joints import joint_limits
from dgtr.model.dgtr import DGTR, DGTRConfig, build_dgtr
from dgtr.geometry.sampling import farthest_point_sample
from dgtr.learning.pointnet2 import GroupingIndices, PointNet2Encoder, SetAbstraction, gather_points, knn

SMALL = dict(n_points=256, sa_centroids=(64, 32, 16), sa_k=(8, 8, 4), n_layers=3, n_queries=5,
             d_model=32, n_heads=4, ffn=32, head_hidden=32, pos_hidden=(16, 32, 32),
             sa_mlps=((16, 16, 32), (32, 32, 48), (48, 48, 64)))


def small_model(seed: int = 0, **overrides) -> DGTR:
    torch.manual_seed(seed)
    return build_dgtr(DGTRConfig(**{**SMALL, **overrides}))


def cloud(B: int = 2, P: int = 256, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return ((torch.rand(B, P, 3, generator=g, dtype=torch.float64) - 0.5) * 0.2).to(dtype)  # a 20 cm cube


def random_rotation(seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return quaternion_to_matrix(torch.randn(4, generator=g, dtype=torch.float64))


# ---------------------------------------------------------------- FPS and kNN

def fps_reference(xyz: np.ndarray, n: int) -> list[int]:
    """The obvious loop: start at 0, add the point farthest from the chosen set."""
    chosen = [0]
    for _ in range(1, n):
        best, best_d = None, -1.0
        for j in range(len(xyz)):
            d = min(float(((xyz[j] - xyz[c]) ** 2).sum()) for c in chosen)
            if d > best_d:
                best, best_d = j, d
        chosen.append(best)
    return chosen


def test_fps_matches_reference_loop():
    xyz = cloud(B=3, P=60, seed=3, dtype=torch.float64)
    idx = farthest_point_sample(xyz, 12)
    assert idx.shape == (3, 12) and idx.dtype == torch.long
    for b in range(3):
        assert idx[b].tolist() == fps_reference(xyz[b].numpy(), 12)
        assert idx[b, 0] == 0 and len(set(idx[b].tolist())) == 12


def test_fps_distinct_float32_and_whole_cloud():
    xyz = cloud(B=2, P=200, seed=4)
    idx = farthest_point_sample(xyz, 200)  # every point, each once
    assert all(sorted(row.tolist()) == list(range(200)) for row in idx)
    assert (idx[:, 0] == 0).all()


def test_fps_refuses_bad_arguments():
    with pytest.raises(ValueError, match=r"\(B, P, 3\)"):
        farthest_point_sample(torch.zeros(10, 3), 2)
    with pytest.raises(ValueError, match="n = 11"):
        farthest_point_sample(torch.zeros(1, 10, 3), 11)


def test_knn_matches_brute_force_sort():
    xyz, query = cloud(B=2, P=80, seed=5, dtype=torch.float64), cloud(B=2, P=30, seed=6, dtype=torch.float64)
    idx = knn(query, xyz, 7)
    assert idx.shape == (2, 30, 7)
    for b in range(2):
        for m in range(30):
            d = ((xyz[b] - query[b, m]) ** 2).sum(-1).numpy()
            assert idx[b, m].tolist() == np.argsort(d, kind="stable")[:7].tolist()


def test_knn_chunked_equals_one_shot(monkeypatch):
    import dgtr.learning.pointnet2 as pn

    xyz = cloud(B=5, P=64, seed=7, dtype=torch.float64)
    whole = knn(xyz[:, :16], xyz, 5)
    monkeypatch.setattr(pn, "KNN_CHUNK_ENTRIES", 16 * 64 * 2)  # two clouds per chunk
    assert torch.equal(knn(xyz[:, :16], xyz, 5), whole)
    assert (whole[..., 0] == torch.arange(16)).all()  # a query in the cloud is its own nearest


def test_gather_points_matches_indexing():
    v = torch.randn(3, 10, 4)
    idx = torch.randint(10, (3, 5, 2))
    ref = torch.stack([v[b][idx[b]] for b in range(3)])
    assert torch.equal(gather_points(v, idx), ref)


def test_grouping_is_rotation_and_translation_invariant():
    enc = PointNet2Encoder((64, 32, 16), (8, 8, 4), ((8,), (8,), (8,)), out_channels=8)
    pts = cloud(B=2, seed=8, dtype=torch.float64)
    moved = pts @ random_rotation().T + torch.tensor([0.3, -0.1, 0.2], dtype=torch.float64)
    a, b = enc.grouping_indices(pts), enc.grouping_indices(moved)
    for x, y in zip(a.centroids + a.neighbours, b.centroids + b.neighbours):
        assert torch.equal(x, y)


@pytest.mark.parametrize("batch_norm", [False, True])
def test_project_before_gather_is_the_same_maths(batch_norm):
    torch.manual_seed(0)
    sa = SetAbstraction(16, 6, 5, (8, 8), batch_norm=batch_norm, project_before_gather=False).double()
    xyz, feats = cloud(B=2, P=40, dtype=torch.float64), torch.randn(2, 40, 5, dtype=torch.float64)
    c, nb = sa.group(xyz)
    plain = sa(xyz, feats, c, nb)[1]
    sa.project_before_gather = True
    assert torch.allclose(sa(xyz, feats, c, nb)[1], plain, atol=1e-10)
    with pytest.raises(ValueError, match="expected 5 channels, got None"):
        sa(xyz, None, c, nb)


def test_grouping_indices_select_and_cat():
    enc = PointNet2Encoder((64, 32, 16), (8, 8, 4), ((8,), (8,), (8,)), out_channels=8)
    pts = cloud(B=3, seed=9)
    whole = enc.grouping_indices(pts)
    parts = GroupingIndices.cat([enc.grouping_indices(pts[i:i + 1]) for i in range(3)])
    assert len(parts) == 3
    for x, y in zip(whole.centroids + whole.neighbours, parts.centroids + parts.neighbours):
        assert torch.equal(x, y)
    one = whole.select(1)
    assert len(one) == 1 and torch.equal(one.neighbours[2], whole.neighbours[2][1:2])


# ---------------------------------------------------------------- the model's contract

@pytest.mark.parametrize("rotation,raw_dim", [("quat", 4), ("6d", 6)])
def test_outputs_shapes_and_ranges(rotation, raw_dim):
    model = small_model(rotation=rotation).eval()
    B, N, L = 2, SMALL["n_queries"], SMALL["n_layers"]
    with torch.no_grad():
        out = model(cloud(B))
    assert set(out) == {"translation", "rotation", "rotation_raw", "joints", "aux_outputs"}
    assert len(out["aux_outputs"]) == L - 1
    lo, hi = joint_limits()
    eye = torch.eye(3)
    for layer in [out] + out["aux_outputs"]:
        assert set(layer) >= {"translation", "rotation", "rotation_raw", "joints"}
        assert layer["translation"].shape == (B, N, 3)
        assert layer["rotation"].shape == (B, N, 3, 3)
        assert layer["rotation_raw"].shape == (B, N, raw_dim)
        assert layer["joints"].shape == (B, N, 22)
        assert (layer["translation"].abs() <= 0.22).all()
        assert ((layer["joints"] >= lo) & (layer["joints"] <= hi)).all()
        R = layer["rotation"]
        assert (R.transpose(-1, -2) @ R - eye).abs().max() < 1e-5
        assert (torch.linalg.det(R) - 1).abs().max() < 1e-5
        if rotation == "quat":
            assert (layer["rotation_raw"].norm(dim=-1) - 1).abs().max() < 1e-5
            assert torch.allclose(quaternion_to_matrix(layer["rotation_raw"]), R, atol=1e-6)
    assert not torch.equal(out["translation"], out["aux_outputs"][0]["translation"])  # layers differ


def test_translation_range_is_a_config_field():
    model = small_model(translation_range=0.01).eval()
    with torch.no_grad():
        assert (model(cloud())["translation"].abs() <= 0.01).all()


def test_precomputed_indices_give_identical_outputs():
    model = small_model().eval()
    pts = cloud(B=3, seed=11)
    with torch.no_grad():
        a = model(pts)
        b = model(pts, model.grouping_indices(pts))
    for key in ("translation", "rotation", "rotation_raw", "joints"):
        assert torch.equal(a[key], b[key])


def test_indices_of_the_wrong_shape_are_refused():
    model = small_model().eval()
    idx = model.grouping_indices(cloud(B=2))
    with pytest.raises(ValueError, match="layer 0 centroids"):
        model(cloud(B=3), idx)


def test_same_seed_same_init_and_outputs():
    a, b, c = small_model(seed=3).eval(), small_model(seed=3).eval(), small_model(seed=4).eval()
    for (n, p), (_, q) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(p, q), n
    pts = cloud(seed=12)
    with torch.no_grad():
        oa, ob, oc = a(pts), b(pts), c(pts)
    assert torch.equal(oa["translation"], ob["translation"]) and torch.equal(oa["joints"], ob["joints"])
    assert not torch.equal(oa["translation"], oc["translation"])


def test_predict_grasps_gives_grasp_batches_and_keeps_the_mode():
    model = small_model().train()
    pts = cloud(B=2)
    grasps = model.predict_grasps(pts, torch.tensor([0.08, 0.12]))
    assert model.training
    assert len(grasps) == 2 and all(len(g) == SMALL["n_queries"] for g in grasps)
    assert torch.allclose(grasps[1].scale, torch.full((SMALL["n_queries"],), 0.12))
    with torch.no_grad():
        ref = model.eval()(pts)
    assert torch.equal(grasps[0].translation, ref["translation"][0])
    assert bool(grasps[0].valid_mask().all())
    grasps[0].validate()
    assert len(model.predict_grasps(pts, 0.1)) == 2
    with pytest.raises(ValueError, match="scale"):
        model.predict_grasps(pts, torch.ones(3))


def test_gradients_reach_every_parameter():
    model = small_model().train()
    out = model(cloud())
    loss = sum(layer[k].sum() for layer in [out] + out["aux_outputs"]
               for k in ("translation", "rotation", "joints"))
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert not missing, f"parameters without a gradient: {missing}"
    nonfinite = [n for n, p in model.named_parameters() if not torch.isfinite(p.grad).all()]
    assert not nonfinite
    # zero at initialisation by construction: decoder layer 0 self-attends over tgt = 0, so its
    # value projection sees LayerNorm(0) = bias = 0
    zero = [n for n, p in model.named_parameters() if p.grad.abs().max() == 0]
    assert all(n.startswith("decoder.layers.0.") for n in zero), zero


@pytest.mark.parametrize("value_pos", [False, True])
def test_value_pos_lets_cross_attention_read_where_the_points_are(value_pos):
    """Memory tokens with one shared feature: without ``value_pos`` every value is the same,
    so the decoder's output cannot depend on the tokens' positions; with it, it must."""
    from dgtr.model.transformer import TransformerDecoder
    torch.manual_seed(0)
    dec = TransformerDecoder(n_layers=2, d_model=16, n_heads=2, ffn=16, dropout=0.0, value_pos=value_pos).eval()
    memory = torch.randn(1, 1, 16).expand(2, 8, 16)  # the same feature at every token, both items
    memory_pos = torch.randn(2, 8, 16)  # the items' tokens lie in different places
    query_pos = torch.randn(1, 3, 16).expand(2, 3, 16)
    with torch.no_grad():
        out = dec(torch.zeros(2, 3, 16), memory, memory_pos, query_pos)[-1]
    gap = float((out[0] - out[1]).abs().max())
    assert (gap > 1e-2) if value_pos else (gap < 1e-5), gap


# ---------------------------------------------------------------- translation = "anchor"

def test_anchor_translation_sits_on_the_object_and_follows_it():
    """With the offset head's output zeroed, each translation is the anchor alone, a convex
    combination of the encoder's sampled points: inside the cloud's box, and moved when the
    cloud is scaled. The absolute head, zeroed the same way, predicts the origin for any
    object: the test fails if the anchor does not reach the output."""
    model = small_model(translation="anchor", dropout=0.0).eval()
    last = model.translation_head[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()  # sigmoid(0) = 0.5: a zero offset
        pts = cloud(B=2)
        t = model(pts)["translation"]  # (B, N, 3)
        lo, hi = pts.amin(dim=1, keepdim=True), pts.amax(dim=1, keepdim=True)
        assert bool(((t >= lo - 1e-6) & (t <= hi + 1e-6)).all())
        t2 = model(2 * pts)["translation"]
    assert float((t2 - t).abs().max()) > 1e-3  # the anchor moved with the bigger object
    # the absolute head, offsets zeroed too, predicts the origin whatever the object
    absolute = small_model(dropout=0.0).eval()
    with torch.no_grad():
        absolute.translation_head[-1].weight.zero_()
        absolute.translation_head[-1].bias.zero_()
        assert float(absolute(pts)["translation"].abs().max()) == 0.0


def test_anchor_attention_gets_a_gradient_from_the_translation():
    model = small_model(translation="anchor").train()
    out = model(cloud())
    sum(layer["translation"].square().sum() for layer in [out] + out["aux_outputs"]).backward()
    for name in ("anchor_query.weight", "anchor_key.weight"):
        grad = dict(model.named_parameters())[name].grad
        assert grad is not None and float(grad.abs().max()) > 0, name


def test_anchor_is_a_config_switch_off_by_default():
    assert DGTRConfig().translation == "absolute"
    assert "anchor_query.weight" not in dict(small_model().named_parameters())
    with pytest.raises(UsageError, match="translation"):
        DGTRConfig(translation="relative")


# ---------------------------------------------------------------- config and input checks

def test_config_round_trip_through_json():
    cfg = DGTRConfig(**{**SMALL, "rotation": "6d"})
    d = json.loads(json.dumps(cfg.to_dict()))
    assert DGTRConfig.from_dict(d) == cfg
    assert DGTRConfig.from_dict({}) == DGTRConfig()
    assert DGTRConfig().sa_centroids == (1024, 512, 128) and DGTRConfig().n_queries == 16
    assert DGTRConfig.from_dict({"value_pos": True}).value_pos and not DGTRConfig().value_pos


def test_config_refuses_unknown_keys_and_bad_values():
    with pytest.raises(ValueError, match="n_querys"):
        DGTRConfig.from_dict({"n_querys": 8})
    with pytest.raises(UsageError, match="rotation"):
        DGTRConfig(rotation="euler")
    with pytest.raises(ValueError, match="layer 0"):
        DGTRConfig(n_points=512)  # 1024 centroids from 512 points
    with pytest.raises(ValueError, match="n_heads"):
        DGTRConfig(d_model=30)


@pytest.mark.parametrize("points,match", [
    (cloud()[0], r"expected shape \(B, P, 3\), got \(256, 3\)"),
    (torch.zeros(2, 256, 4), r"expected shape \(B, P, 3\), got \(2, 256, 4\)"),
    (cloud(P=63), r"63 points per cloud .* need P >= 64"),
    (torch.zeros(2, 256, 3, dtype=torch.long), "float"),
])
def test_bad_points_are_refused(points, match):
    with pytest.raises(ValueError, match=match):
        small_model()(points)


def test_nan_points_are_refused():
    pts = cloud(B=3)
    pts[1, 7, 2] = float("nan")
    with pytest.raises(ValueError, match=r"NaN or Inf in clouds \[1\]"):
        small_model()(pts)
    with pytest.raises(ValueError, match="NaN"):
        small_model().predict_grasps(pts, 0.1)
