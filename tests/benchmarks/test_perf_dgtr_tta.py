"""One DGTR forward pass, one training step and AB-TTA per object, read as ratios to the
forward pass (pytest-benchmark, group ``dgtr-ratios``: run side by side in one session and
read the ratios off the table)::

    python -m pytest tests/benchmarks/test_perf_dgtr_tta.py --benchmark-enable --benchmark-columns=median,rounds

Two model configurations: ``paper`` (the built-in defaults: 4,096 points, centroids
1024/512/128) and ``shipped`` (``dgtr/model/configs/mini_cpu.toml``: 1,024 points,
256/128/64, 6-D rotation). The training step is :meth:`Trainer.train_step` of the
shipped configuration on ``mini:train``: batch 32, DMT (Hungarian matching on every
decoder layer, the five DMT losses) and SMPT (static matching, + object penetration and
distance). AB-TTA: 16 grasps on one 4,096-point observation cloud, the default 200 steps.

In the test suite they run once, untimed, on small sizes (``--benchmark-disable``).
"""
from pathlib import Path

import pytest
import torch

from dgtr.hand.model import HandModel
from dgtr.model.config import TrainConfig
from dgtr.model.dgtr import DGTRConfig, build_dgtr
from dgtr.model.tta import TTAConfig, ab_tta

SHIPPED = Path(__file__).resolve().parents[2] / "dgtr" / "model" / "configs" / "mini_cpu.toml"


def _config(name: str) -> DGTRConfig:
    return DGTRConfig() if name == "paper" else TrainConfig.from_toml(SHIPPED).model


@pytest.fixture(scope="module")
def cloud():
    return torch.randn(1, 4096, 3) * 0.05


@pytest.mark.parametrize("config", ["paper", "shipped"])
@pytest.mark.benchmark(group="dgtr-ratios")
def test_forward_batch1(benchmark, cloud, config):
    torch.manual_seed(0)
    cfg = _config(config)
    model = build_dgtr(cfg).eval()
    pts = cloud[:, :cfg.n_points]
    with torch.no_grad():
        out = benchmark(lambda: model(pts))
    assert out["translation"].shape == (1, cfg.n_queries, 3)


@pytest.mark.parametrize("stage", ["dmt", "smpt"])
@pytest.mark.benchmark(group="dgtr-ratios")
def test_train_step_shipped_batch32(benchmark, stage, tmp_path):
    from dgtr.learning.registry import get_recipe
    from dgtr.learning.trainer import Trainer

    disabled = benchmark.disabled
    cfg = TrainConfig.from_toml(SHIPPED).override(
        ["train.dmt_steps=1", "train.smw_steps=0", "train.smpt_steps=100", "train.threads=0"]
        + (["train.batch_size=2"] if disabled else []))
    trainer = Trainer(get_recipe("dgtr"), cfg, tmp_path, progress=False, log=lambda _: None)
    if stage == "smpt":
        trainer.train_step()  # DMT's one step; the next records the matching

        def run():
            trainer.step = 1
            return trainer.train_step()
    else:
        def run():
            trainer.step = 0
            return trainer.train_step()
    terms = benchmark.pedantic(run, rounds=1 if disabled else 3, iterations=1, warmup_rounds=0 if disabled else 1)
    assert ("loss_object_penetration" in terms) == (stage == "smpt")


@pytest.mark.benchmark(group="dgtr-ratios")
def test_ab_tta_16_grasps_one_object(benchmark, cloud):
    torch.manual_seed(0)
    model = build_dgtr(DGTRConfig()).eval()
    with torch.no_grad():
        grasps = model.predict_grasps(cloud, torch.ones(1))[0]
    hand = HandModel(n_surface_points=1024)
    disabled = benchmark.disabled
    cfg = TTAConfig(steps=2 if disabled else TTAConfig().steps)
    out = benchmark.pedantic(lambda: ab_tta(hand, grasps, cloud[0], cfg), rounds=1 if disabled else 3,
                             iterations=1, warmup_rounds=0)
    assert len(out) == 16


@pytest.fixture(scope="module")
def val_object():
    """The shipped DGTR's 16 raw grasps of the first validation object of ``mini:train``, and
    its observation cloud (``bench run``'s: 4,096 points, seed 0)."""
    import json

    from bench.evaluate import observations
    from dgtr.data.specs import open_dataset
    from dgtr.model.method import SHIPPED_CHECKPOINT, DGTRMethod

    code = json.loads((SHIPPED_CHECKPOINT / "split.json").read_text())["val"][0]
    ds = open_dataset("mini:train")
    obs = observations(code, ds.load_object(code), ds.grasps(code).scale.numpy())
    method = DGTRMethod(tta=False)
    return method.hand, method.predict(obs, seed=0)[0], obs[0].points


#: the defaults before the [learning] issue's faster AB-TTA, through TTAConfig's fields
OLD_TTA = dict(steps=200, lr_joints=5e-3, lr_rotation=1e-3, lr_schedule="constant", nearest_candidates=0,
               nearest_tree=False, pen_margin=0.0, moderate_translation=True)


@pytest.mark.parametrize("setting", ["old_default", "candidate_lists", "new_default"])
@pytest.mark.benchmark(group="ab-tta-old-vs-new")
def test_ab_tta_old_vs_new_default(benchmark, val_object, setting):
    """AB-TTA of one object's 16 grasps: the old default (200 constant-lr steps, every
    keypoint and every cloud point each step), the new (:class:`TTAConfig`'s: a k-d tree
    for the nearest points, cached pairs for the penetration) and the new with the
    candidate lists instead of the tree (what GPUs use). The same grasps from all three,
    to rounding (``tests/test_dgtr_tta_cloud.py``). The tree before the k-d tree and the
    pairs, against this one: ``scripts/tta_speed_trees.py``."""
    import dataclasses

    hand, grasps, cloud = val_object
    cfg = {"old_default": TTAConfig(**OLD_TTA), "candidate_lists": TTAConfig(nearest_tree=False),
           "new_default": TTAConfig()}[setting]
    disabled = benchmark.disabled
    if disabled:
        cfg = dataclasses.replace(cfg, steps=2)
    with torch.enable_grad():
        out = benchmark.pedantic(lambda: ab_tta(hand, grasps, cloud, cfg), rounds=1 if disabled else 3,
                                 iterations=1, warmup_rounds=0)
    assert len(out) == 16 and not torch.equal(out.joints, grasps.joints)
