"""The shipped DGTR checkpoints (the default, dgtr/model/weights/dgtr_mini_pen23, and the three
before it beside it, dgtr_mini_aug23, dgtr_mini_full23 and dgtr_mini): they load without pickled code, match
their recorded training config, and predict valid grasps on a test object."""
from __future__ import annotations

import json

import pytest
import torch

from dgtr.model.config import TrainConfig
from dgtr.model.method import SHIPPED_CHECKPOINT, DGTRMethod, load_dgtr


#: the first checkpoint, the default before issue 23's second retrain (its TRAINING.md)
FIRST = SHIPPED_CHECKPOINT.parent / "dgtr_mini"
#: issue 23's second retrain, the default before the third (its TRAINING.md)
SECOND = SHIPPED_CHECKPOINT.parent / "dgtr_mini_full23"
#: issue 23's third retrain, the default before this one (its TRAINING.md)
THIRD = SHIPPED_CHECKPOINT.parent / "dgtr_mini_aug23"


@pytest.mark.parametrize("checkpoint", [SHIPPED_CHECKPOINT, THIRD, SECOND, FIRST],
                         ids=["default", "third", "second", "first"])
def test_shipped_checkpoint_is_complete_and_small(checkpoint):
    files = {p.name: p.stat().st_size for p in checkpoint.iterdir()}
    assert {"config.json", "weights.pt", "config.toml", "losses.csv", "TRAINING.md"} <= set(files)
    assert files["weights.pt"] < 20 * 2**20  # the limit
    doc = json.loads((checkpoint / "config.json").read_text())
    # the config the run dumped is the one the weights were saved with
    # (compared as configs: a field added since the run reads as its default in both)
    assert TrainConfig.from_toml(checkpoint / "config.toml") == TrainConfig.from_dict(doc["config"])
    # the run's final weights, or the stage end chosen on validation (bench ship --step)
    total = TrainConfig.from_dict(doc["config"]).train.total_steps
    assert doc["meta"]["trained_steps"] == doc["meta"].get("selected_step", total) <= total
    state = torch.load(checkpoint / "weights.pt", weights_only=True)
    assert not any(k.startswith(("optim.", "matching.")) for k in state)  # weights only


def test_shipped_checkpoint_predicts_valid_grasps():
    from bench.evaluate import observations
    from dgtr.data.specs import open_dataset

    model, cfg = load_dgtr(SHIPPED_CHECKPOINT)
    ds = open_dataset("mini:test")
    code = ds.codes[0]
    obs = observations(code, ds.load_object(code), ds.grasps(code, dtype=torch.float64).scale.numpy(), seed=0)
    raw = DGTRMethod(tta=False).predict(obs, seed=0)
    assert [len(g) for g in raw] == [cfg.model.n_queries] * len(obs)
    for g, o in zip(raw, obs):
        assert bool(g.valid_mask().all()) and torch.allclose(g.scale.double(), torch.tensor(o.scale).double())
        assert float(g.translation.abs().max()) <= cfg.model.translation_range + 1e-6
    star = DGTRMethod(top_k=4, tta_steps=3).predict(obs[:1], seed=0)[0]
    assert len(star) == 4 and bool(star.valid_mask().all())


def _palm_spread(checkpoint) -> float:
    """Per query, the spread (std, metres) of the raw network's palm across the first 4
    mini:test objects, averaged over the queries (0 for an object-blind network)."""
    from bench.evaluate import observations
    from dgtr.data.specs import open_dataset

    ds, method, palms = open_dataset("mini:test"), DGTRMethod(checkpoint=str(checkpoint), tta=False), []
    for code in ds.codes[:4]:
        obs = observations(code, ds.load_object(code), ds.grasps(code, dtype=torch.float64).scale.numpy()[:1], seed=0)
        palms.append(method.predict(obs, seed=0)[0].translation.float())  # (N, 3)
    return float(torch.stack(palms).std(0).norm(dim=-1).mean())


#: the bound between the retrains (the default: 7.2 cm; the third 6.9 cm; the second 4.8 cm) and
#: the first checkpoint, dgtr_mini (2.0 cm)
SPREAD_BOUND = 0.03


def test_the_retrained_network_predicts_different_grasps_for_different_objects():
    """Issue 23: the default's raw palms move with the object, as the second retrain's did."""
    assert _palm_spread(SHIPPED_CHECKPOINT) > SPREAD_BOUND
    assert _palm_spread(SECOND) > SPREAD_BOUND


def test_the_spread_bound_fails_on_the_nearly_object_blind_checkpoint():
    """The bound above is not one any network passes: dgtr_mini, whose palm ratio is 0.96
    (object-blind 0.98), stays under it."""
    assert _palm_spread(FIRST) < SPREAD_BOUND
