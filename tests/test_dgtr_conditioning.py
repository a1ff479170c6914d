"""DGTR's grasps depend on the object: a tiny network trained on two clearly different
objects puts each object's palms at that object's grasps (the swap test of ``bench
diagnose``, on palms), and the same figure cannot tell an object-blind model's apart."""
from __future__ import annotations

import math

import pytest
import torch

from dgtr.geometry.rotations import axis_angle_to_matrix
from dgtr.hand.joints import joint_limits
from dgtr.model.criterion import SetCriterion
from dgtr.model.dgtr import DGTRConfig, build_dgtr
from dgtr.model.matcher import HungarianMatcher

TINY = dict(n_points=128, sa_centroids=(32, 16, 8), sa_k=(8, 4, 4), d_model=32, ffn=32, n_heads=2, n_layers=2,
            n_queries=4, head_hidden=32, dropout=0.0)


def _two_objects():
    """An elongated box along x and the same box turned 90 degrees about y (along z), each
    with 4 grasps at its two ends: ``(clouds (2, 128, 3), targets)``."""
    g = torch.Generator().manual_seed(0)
    box = (torch.rand(128, 3, generator=g) * 2 - 1) * torch.tensor([0.09, 0.02, 0.02])
    ends = torch.tensor([[0.11, 0.0, 0.03], [0.11, 0.0, -0.03], [-0.11, 0.0, 0.03], [-0.11, 0.0, -0.03]])
    lo, hi = joint_limits(dtype=torch.float32)
    R = axis_angle_to_matrix(torch.tensor([0.0, math.pi / 2, 0.0]))
    clouds, targets = [], []
    for turn in (torch.eye(3), R):
        clouds.append(box @ turn.T)
        targets.append(dict(translation=ends @ turn.T, rotation=turn.expand(4, 3, 3).clone(),
                            joints=(lo + 0.4 * (hi - lo)).expand(4, 22).clone()))
    return torch.stack(clouds), targets


def _train(clouds: torch.Tensor, targets, steps: int = 150):
    torch.manual_seed(0)
    model = build_dgtr(DGTRConfig(pos_norm="batch", **TINY))
    weights = dict(translation=10.0, joints=10.0, rotation=10.0, chamfer=0.0, self_penetration=0.0,
                   object_penetration=0.0, distance=0.0)
    crit = SetCriterion(HungarianMatcher(), None, weights)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(steps):
        loss = crit(model(clouds), targets)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        return model(clouds)["translation"]  # (2, N, 3)


def _palm_ratio(pred: torch.Tensor, targets) -> float:
    """Mean nearest-ground-truth palm distance to the own object's grasps over that to the
    other object's (1: the predictions do not depend on which object they are for)."""
    def d(p, t):
        return torch.cdist(p, t).amin(1).mean()
    own = d(pred[0], targets[0]["translation"]) + d(pred[1], targets[1]["translation"])
    other = d(pred[0], targets[1]["translation"]) + d(pred[1], targets[0]["translation"])
    return float(own / other)


@pytest.fixture(scope="module")
def case():
    return _two_objects()


def test_a_trained_network_puts_each_objects_palms_at_its_own_grasps(case):
    clouds, targets = case
    assert _palm_ratio(_train(clouds, targets), targets) < 0.5


def test_the_figure_cannot_separate_an_object_blind_model(case):
    clouds, targets = case
    blind = clouds[:1].expand(2, -1, -1).contiguous()  # both items show the network the same cloud
    assert _palm_ratio(_train(blind, targets), targets) == pytest.approx(1.0, abs=1e-6)
