"""DGTR's matcher and set criterion on hand-built output dicts (no model needed)."""
from __future__ import annotations

import itertools
import math

import pytest
import torch

from dgtr.geometry.rotations import axis_angle_to_matrix, quaternion_to_matrix
from dgtr.grasp import GraspBatch
from dgtr.hand.joints import joint_limits
from dgtr.hand.penetration import penetration_energy
from dgtr.model.criterion import CHAMFER_POINTS, LOSS_NAMES, PENETRATION_POINTS, STAGE_WEIGHTS, SetCriterion
from dgtr.model.matcher import HungarianMatcher, rotation_distance

DT = torch.float64


def random_grasps(shape: tuple[int, ...], gen: torch.Generator, *, spread: float = 0.05) -> dict:
    lo, hi = joint_limits(dtype=DT)
    return dict(translation=torch.randn(*shape, 3, generator=gen, dtype=DT) * spread,
                rotation=quaternion_to_matrix(torch.randn(*shape, 4, generator=gen, dtype=DT)),
                joints=lo + torch.rand(*shape, 22, generator=gen, dtype=DT) * (hi - lo))


def sphere(n: int = 256, radius: float = 0.04, centre=(0.0, 0.0, 0.0), seed: int = 0) -> torch.Tensor:
    p = torch.randn(n, 3, generator=torch.Generator().manual_seed(seed), dtype=DT)
    return p / p.norm(dim=-1, keepdim=True) * radius + torch.tensor(centre, dtype=DT)


def make_case(B: int, N: int, sizes: list[int], seed: int = 0, points: torch.Tensor | None = None):
    gen = torch.Generator().manual_seed(seed)
    outputs = random_grasps((B, N), gen)
    pts = sphere() if points is None else points
    targets = [{**random_grasps((G,), gen), "points": pts, "scale": 0.1} for G in sizes]
    return outputs, targets


def one_item(outputs: dict, b: int) -> dict:
    return {k: outputs[k][b] for k in ("translation", "rotation", "joints")}


def criterion(hand, stage: str = "smpt", **kw) -> SetCriterion:
    return SetCriterion(HungarianMatcher(), hand, STAGE_WEIGHTS[stage], **kw)


def pairs(idx) -> set[tuple[int, int]]:
    i, j = idx
    return set(zip(i.tolist(), j.tolist()))


# ---------------------------------------------------------------------- matcher
@pytest.mark.parametrize("G", [1, 2, 3, 4, 5, 6])
def test_matcher_is_optimal_against_brute_force(G):
    matcher, N = HungarianMatcher(), 4
    for seed in range(5):
        outputs, targets = make_case(1, N, [G], seed=seed)
        C = matcher.cost_matrix(one_item(outputs, 0), targets[0])  # (N, G)
        assert C.shape == (N, G)
        (i, j), = matcher(outputs, targets)
        k = min(N, G)
        assert i.dtype == j.dtype == torch.int64 and len(i) == len(j) == k
        assert len(set(i.tolist())) == len(set(j.tolist())) == k
        assert 0 <= int(i.min()) and int(i.max()) < N and 0 <= int(j.min()) and int(j.max()) < G
        if G <= N:  # every target gets a distinct query
            best = min(sum(C[p[t], t] for t in range(G)) for p in itertools.permutations(range(N), G))
        else:  # every query gets a distinct target
            best = min(sum(C[q, p[q]] for q in range(N)) for p in itertools.permutations(range(G), N))
        assert float(C[i, j].sum()) == pytest.approx(float(best), abs=1e-12)


def test_matcher_batched_equals_per_item_and_handles_empty_targets():
    matcher, sizes = HungarianMatcher(), [3, 0, 6, 4]
    outputs, targets = make_case(len(sizes), 4, sizes, seed=7)
    indices = matcher(outputs, targets)
    assert [len(i) for i, _ in indices] == [3, 0, 4, 4]
    for b, (i, j) in enumerate(indices):
        alone = matcher({k: v[b:b + 1] for k, v in outputs.items()}, [targets[b]])[0]
        assert pairs((i, j)) == pairs(alone)
        assert tuple(matcher.cost_matrix(one_item(outputs, b), targets[b]).shape) == (4, sizes[b])


def test_matcher_is_invariant_to_target_order():
    matcher = HungarianMatcher()
    for G in (2, 4, 6):
        outputs, targets = make_case(1, 4, [G], seed=G)
        perm = torch.randperm(G, generator=torch.Generator().manual_seed(1))
        shuffled = [{**targets[0], **{k: targets[0][k][perm] for k in ("translation", "rotation", "joints")}}]
        (i, j), = matcher(outputs, targets)
        (i2, j2), = matcher(outputs, shuffled)
        assert pairs((i, j)) == pairs((i2, perm[j2]))  # relabelled back to the original targets


def test_matcher_cost_terms_by_hand():
    matcher = HungarianMatcher(w_translation=2.0, w_joints=1.0, w_rotation=2.0, translation_range=0.22)
    lo, hi = joint_limits(dtype=DT)
    eye = torch.eye(3, dtype=DT)
    pred = dict(translation=torch.tensor([[0.044, 0.0, -0.022]], dtype=DT), rotation=eye[None],
                joints=((lo + hi) / 2)[None])
    q_gt = pred["joints"].clone()
    q_gt[0, :2] += 0.1 * (hi - lo)[:2]  # two joints 10% of their range away
    tgt = dict(translation=torch.zeros(1, 3, dtype=DT), joints=q_gt,
               rotation=axis_angle_to_matrix(torch.tensor([[0.0, 0.0, math.pi]], dtype=DT)))
    # translation: |0.1| + |0.05| (sum over axes); joints: 0.1 + 0.1; rotation 180 deg: 1 - 0
    expected = 2.0 * 0.15 + 1.0 * 0.2 + 2.0 * 1.0
    assert float(matcher.cost_matrix(pred, tgt)[0, 0]) == pytest.approx(expected, abs=1e-9)


def test_matcher_rejects_non_finite_predictions():
    outputs, targets = make_case(1, 3, [2])
    outputs["translation"][0, 1, 0] = float("nan")
    with pytest.raises(ValueError, match="item 0"):
        HungarianMatcher()(outputs, targets)


# ---------------------------------------------------------------------- losses
def identical_case():
    outputs, _ = make_case(2, 3, [3, 3], seed=2)
    targets = [{**one_item(outputs, b), "points": sphere(), "scale": 0.1} for b in range(2)]
    indices = [(torch.arange(3), torch.arange(3))] * 2
    return outputs, targets, indices


@pytest.mark.parametrize("name", ["translation", "joints", "rotation", "chamfer"])
def test_loss_is_zero_for_identical_prediction_and_target(hand64, name):
    outputs, targets, indices = identical_case()
    value = criterion(hand64).losses[name](outputs, targets, indices, 6)[f"loss_{name}"]
    assert abs(float(value)) < 1e-12


def test_chamfer_equals_the_full_distance_matrix_reference(hand64):
    """The gradient-free nearest-neighbour pass plus exact recomputation gives the value
    and gradient of the plain ``cdist(...).min`` formula."""
    outputs, targets = make_case(2, 3, [2, 3], seed=9)
    outputs["translation"].requires_grad_(True)
    indices = HungarianMatcher()(outputs, targets)
    value = criterion(hand64).loss_chamfer(outputs, targets, indices, 5)["loss_chamfer"]
    (grad,) = torch.autograd.grad(value, outputs["translation"])
    b = torch.cat([torch.full((len(i),), k) for k, (i, _) in enumerate(indices)])
    i = torch.cat([i for i, _ in indices])
    gt = {k: torch.cat([t[k][j] for t, (_, j) in zip(targets, indices)]) for k in ("translation", "rotation", "joints")}
    p = hand64.surface_points(hand64.link_poses(GraspBatch(outputs["translation"][b, i], outputs["rotation"][b, i],
                                                           outputs["joints"][b, i], torch.ones(len(b), dtype=DT))))
    g = hand64.surface_points(hand64.link_poses(GraspBatch(gt["translation"], gt["rotation"], gt["joints"],
                                                           torch.ones(len(b), dtype=DT))))
    d2 = torch.cdist(p, g) ** 2  # (M, S, S)
    ref = CHAMFER_POINTS * (d2.amin(2).mean(1) + d2.amin(1).mean(1)).sum() / 5  # the paper's sum over 1,024
    (ref_grad,) = torch.autograd.grad(ref, outputs["translation"])
    assert float(value.detach()) == pytest.approx(float(ref.detach()), rel=1e-9)
    assert torch.allclose(grad, ref_grad, rtol=1e-6, atol=1e-12)


def test_rotation_is_sign_free():
    q = torch.randn(5, 4, generator=torch.Generator().manual_seed(0), dtype=DT)
    q = q / q.norm(dim=-1, keepdim=True)
    assert rotation_distance(q, -q).abs().max() < 1e-12
    assert rotation_distance(q, q).abs().max() < 1e-12
    # a 180-degree rotation about z: the matrices of q and -q agree, and the loss sees 0
    q180 = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=DT)
    R = quaternion_to_matrix(q180)
    outputs = dict(translation=torch.zeros(1, 1, 3, dtype=DT), rotation=R[None], joints=torch.zeros(1, 1, 22, dtype=DT))
    targets = [dict(translation=torch.zeros(1, 3, dtype=DT), rotation=quaternion_to_matrix(-q180),
                    joints=torch.zeros(1, 22, dtype=DT), points=sphere(), scale=0.1)]
    crit = SetCriterion(HungarianMatcher(), None, STAGE_WEIGHTS["dmt"])
    value = crit.loss_rotation(outputs, targets, [(torch.tensor([0]), torch.tensor([0]))], 1)["loss_rotation"]
    assert abs(float(value)) < 1e-12
    # and 90 degrees about x: 1 - cos(45 deg)
    targets[0]["rotation"] = axis_angle_to_matrix(torch.tensor([[math.pi / 2, 0, 0]], dtype=DT))
    outputs["rotation"] = torch.eye(3, dtype=DT)[None, None]
    value = crit.loss_rotation(outputs, targets, [(torch.tensor([0]), torch.tensor([0]))], 1)["loss_rotation"]
    assert float(value) == pytest.approx(1 - math.cos(math.pi / 4), abs=1e-12)


def test_translation_smooth_l1_by_hand():
    outputs, targets, indices = identical_case()
    outputs["translation"] = outputs["translation"].clone()
    outputs["translation"][0, 0] += torch.tensor([0.044, 0.0, 0.0], dtype=DT)  # 0.1 normalised: 0.5 * 0.1^2
    outputs["translation"][1, 2] += torch.tensor([0.0, -0.88, 0.0], dtype=DT)  # 2.0 normalised: 2 - 0.5
    crit = SetCriterion(HungarianMatcher(), None, STAGE_WEIGHTS["dmt"])
    value = crit.loss_translation(outputs, targets, indices, 6)["loss_translation"]
    assert float(value) == pytest.approx((0.005 + 1.5) / 6, abs=1e-12)


def inside_points(hand, T_obj_link: torch.Tensor, n: int = 16, depth: float = 0.002) -> torch.Tensor:
    """``n`` points at least ``depth`` inside the (single) hand ``T_obj_link (1, L, 4, 4)``."""
    centre = T_obj_link[0, :, :3, 3].mean(0)
    cand = centre + 0.1 * torch.randn(20000, 3, generator=torch.Generator().manual_seed(0), dtype=DT)
    sd = hand.signed_distance(T_obj_link, cand[None])[0]
    inside = cand[sd > depth]
    assert len(inside) >= n
    return inside[:n]


def single_hand(hand):
    lo, hi = joint_limits(dtype=DT)
    outputs = dict(translation=torch.zeros(1, 1, 3, dtype=DT, requires_grad=True),
                   rotation=torch.eye(3, dtype=DT)[None, None], joints=((lo + hi) / 3)[None, None])
    T = hand.link_poses(GraspBatch(outputs["translation"][0].detach(), outputs["rotation"][0], outputs["joints"][0],
                                   torch.ones(1, dtype=DT)))
    return outputs, T, [(torch.tensor([0]), torch.tensor([0]))]


def test_object_penetration_zero_far_positive_inside_with_gradient(hand64):
    outputs, T, indices = single_hand(hand64)
    crit = criterion(hand64)
    gt = {k: v[0].detach() for k, v in outputs.items()}
    far = [{**gt, "points": sphere(centre=(1.0, 0.0, 0.0)), "scale": 0.1}]
    value = crit.loss_object_penetration(outputs, far, indices, 1)["loss_object_penetration"]
    assert float(value.detach()) == 0.0
    value.backward()  # connected even when nothing is inside
    pts = torch.cat([inside_points(hand64, T), sphere(centre=(1.0, 0.0, 0.0))])
    near = [{**gt, "points": pts, "scale": 0.1}]
    outputs["translation"].grad = None
    value = crit.loss_object_penetration(outputs, near, indices, 1)["loss_object_penetration"]
    sd = hand64.signed_distance(T, pts[None])[0]
    # squared depths, summed as over the paper's 4,096 points
    scaled = PENETRATION_POINTS / len(pts) * sd.clamp_min(0).square().sum()
    assert float(value.detach()) == pytest.approx(float(scaled), rel=1e-9)
    assert float(value.detach()) > 0
    value.backward()
    assert outputs["translation"].grad.abs().sum() > 0


def test_penetration_kernel_exponent_keeps_the_default(hand64):
    _, T, _ = single_hand(hand64)
    pts = torch.cat([inside_points(hand64, T), sphere()])[None]
    sd = hand64.signed_distance(T, pts)
    assert torch.allclose(penetration_energy(hand64, T, pts), sd.clamp_min(0).sum(-1), rtol=1e-12, atol=0)
    assert torch.allclose(penetration_energy(hand64, T, pts, exponent=2), sd.clamp_min(0).square().sum(-1))


def test_distance_loss_zero_when_far_and_decreasing_when_close(hand64):
    outputs, T, indices = single_hand(hand64)
    crit = criterion(hand64, contact_threshold=0.02)
    gt = {k: v[0].detach() for k, v in outputs.items()}
    cand = hand64.contact_candidates(T)[0]  # (140, 3)
    far = [{**gt, "points": sphere(centre=(0.0, 0.0, 0.5)), "scale": 0.1}]  # every candidate > 2 cm away
    assert float(crit.loss_distance(outputs, far, indices, 1)["loss_distance"].detach()) == 0.0
    close = [{**gt, "points": cand + torch.tensor([0.0, 0.0, 0.01], dtype=DT), "scale": 0.1}]
    value = crit.loss_distance(outputs, close, indices, 1)["loss_distance"]
    assert 0 < float(value.detach()) <= 0.01
    value.backward()
    g = outputs["translation"].grad
    stepped = {**outputs, "translation": (outputs["translation"] - 1e-3 * g / g.norm()).detach()}
    assert float(crit.loss_distance(stepped, close, indices, 1)["loss_distance"]) < float(value.detach())


# ---------------------------------------------------------------------- forward
def with_aux(outputs: dict, n_aux: int, seed: int = 5) -> dict:
    gen = torch.Generator().manual_seed(seed)
    B, N = outputs["translation"].shape[:2]
    return {**outputs, "aux_outputs": [random_grasps((B, N), gen) for _ in range(n_aux)]}


def loss_values(out: dict) -> dict:
    return {k: float(v) for k, v in out.items() if k.startswith("loss")}


def test_static_matching_with_the_matchers_indices_equals_dynamic(hand64):
    outputs, targets = make_case(2, 4, [3, 6], seed=3)
    outputs = with_aux(outputs, 2)
    crit = criterion(hand64)
    dynamic = crit(outputs, targets)
    static = crit(outputs, targets, dynamic["indices"], aux_indices=dynamic["aux_indices"])
    assert loss_values(static) == pytest.approx(loss_values(dynamic), rel=1e-12, abs=1e-15)
    # reusing the final layer's indices for every layer: the final layer's terms agree
    reused = crit(outputs, targets, dynamic["indices"])
    assert all(pairs(a) == pairs(b) for layer in reused["aux_indices"] for a, b in zip(layer, dynamic["indices"]))
    final = {k: v for k, v in loss_values(dynamic).items() if "aux" not in k and k != "loss"}
    assert {k: loss_values(reused)[k] for k in final} == pytest.approx(final, rel=1e-12, abs=1e-15)


def test_static_matching_uses_the_recorded_assignment(hand64):
    outputs, targets = make_case(2, 4, [3, 2], seed=4)
    crit = criterion(hand64, "dmt")
    dynamic = crit(outputs, targets)
    recorded = [(torch.tensor([3, 0, 1]), torch.tensor([0, 1, 2])), (torch.tensor([2, 1]), torch.tensor([1, 0]))]
    assert any(pairs(a) != pairs(b) for a, b in zip(recorded, dynamic["indices"]))
    static = crit(outputs, targets, recorded)
    assert all(pairs(a) == pairs(b) for a, b in zip(static["indices"], recorded))
    # the translation term, by hand, on the recorded pairs
    r, total = 0.22, 0.0
    for b, (i, j) in enumerate(recorded):
        d = ((outputs["translation"][b, i] - targets[b]["translation"][j]) / (2 * r)).abs()
        total += float(torch.where(d < 1, 0.5 * d ** 2, d - 0.5).sum())
    assert float(static["loss_translation"]) == pytest.approx(10.0 * total / 5, rel=1e-12)
    with pytest.raises(ValueError, match=r"indices\[1\]"):
        crit(outputs, targets, [recorded[0], (torch.tensor([0, 1]), torch.tensor([0, 2]))])  # target 2 of 2
    with pytest.raises(ValueError, match="one-to-one"):
        crit(outputs, targets, [recorded[0], (torch.tensor([0, 0]), torch.tensor([0, 1]))])


def test_weights_must_name_every_loss_exactly(hand64):
    good = dict(STAGE_WEIGHTS["smpt"])
    with pytest.raises(ValueError, match="did you mean 'chamfer'"):
        SetCriterion(HungarianMatcher(), hand64, {**good, "chamfr": 1.0})
    missing = {k: v for k, v in good.items() if k != "distance"}
    with pytest.raises(ValueError, match="no weight for the losses \\['distance'\\]"):
        SetCriterion(HungarianMatcher(), hand64, missing)
    with pytest.raises(ValueError, match="non-negative"):
        SetCriterion(HungarianMatcher(), hand64, {**good, "joints": -1.0})
    with pytest.raises(ValueError, match="translation_range"):
        SetCriterion(HungarianMatcher(translation_range=0.3), hand64, good)


def test_aux_layers_get_suffixed_keys_and_sum_into_loss(hand64):
    outputs, targets = make_case(2, 3, [2, 4], seed=6)
    out = criterion(hand64, "dmt")(with_aux(outputs, 2), targets)
    active = [n for n in LOSS_NAMES if STAGE_WEIGHTS["dmt"][n] != 0]
    expected = {f"loss_{n}{s}" for n in active for s in ("", "_aux0", "_aux1")}
    assert {k for k in out if k.startswith("loss_")} == expected  # zero-weight losses are not computed
    assert float(out["loss"]) == pytest.approx(sum(float(out[k]) for k in expected), rel=1e-12)
    assert len(out["aux_indices"]) == 2


def test_empty_targets_give_a_connected_zero(hand64):
    outputs, targets = make_case(2, 3, [0, 0], seed=1)
    outputs["translation"].requires_grad_(True)
    out = criterion(hand64)(outputs, targets)
    assert float(out["loss"].detach()) == 0.0 and all(len(i) == 0 for i, _ in out["indices"])
    out["loss"].backward()


def test_adam_lowers_the_total_loss(hand32):
    gen = torch.Generator().manual_seed(0)
    B, N = 2, 3
    lo, hi = joint_limits()
    t = torch.nn.Parameter(torch.randn(B, N, 3, generator=gen) * 0.05)
    quat = torch.nn.Parameter(torch.randn(B, N, 4, generator=gen))
    u = torch.nn.Parameter(torch.randn(B, N, 22, generator=gen))  # joints = lo + sigmoid(u) (hi - lo)
    pts = sphere(512, radius=0.03).float()
    tg = random_grasps((B, 2), gen)
    targets = [{k: v[b].float() for k, v in tg.items()} | {"points": pts, "scale": 0.1} for b in range(B)]
    crit = SetCriterion(HungarianMatcher(), hand32, STAGE_WEIGHTS["smpt"])
    opt = torch.optim.Adam([t, quat, u], lr=0.03)
    history = []
    for _ in range(15):
        outputs = dict(translation=t, rotation=quaternion_to_matrix(quat), joints=lo + torch.sigmoid(u) * (hi - lo))
        loss = crit(outputs, targets)["loss"]
        history.append(float(loss.detach()))
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert all(math.isfinite(v) for v in history)
    assert history[-1] < 0.7 * history[0]
