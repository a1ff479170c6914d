"""Where DGTR's train-mode vs eval-mode output gap comes from (`bench diagnose`'s
"train/eval gap", split by module kind).

For a checkpoint and the first N clouds of a split, the mean palm distance (cm) and
rotation angle (deg) between the eval-mode outputs and the outputs with only one kind of
module in train mode: BatchNorm (batch statistics of these N clouds), ``nn.Dropout``, the
attention dropout of ``nn.MultiheadAttention``; then all of them (``model.train()``, what
`bench diagnose` reports). BatchNorm's running statistics are put back after each pass.
Run from the repository root:

    python scripts/train_eval_gap_parts.py [CHECKPOINT] [DATASET] [N]
        (defaults: dgtr/model/weights/dgtr_mini, mini:test, 10)
"""
from __future__ import annotations

import sys

import torch

from bench.diagnose import output_gap


@torch.no_grad()
def gap_parts(model: torch.nn.Module, clouds: torch.Tensor, *, seed: int = 0) -> dict[str, tuple[float, float]]:
    """``{part: (palm_cm, rotation_deg)}`` against eval mode, for ``clouds (B, P, 3)``."""
    kinds = dict(batchnorm=(torch.nn.modules.batchnorm._BatchNorm,), dropout=(torch.nn.Dropout,),
                 attention_dropout=(torch.nn.MultiheadAttention,))
    buffers = {k: v.clone() for k, v in model.named_buffers()}
    model.eval()
    ref = model(clouds)
    out = {}
    for name, types in [*kinds.items(), ("all (model.train())", None)]:
        model.eval()
        if types is None:
            model.train()
        else:
            for m in model.modules():
                if isinstance(m, types):
                    m.train()
        torch.manual_seed(seed)
        out[name] = output_gap(ref, model(clouds))
        for k, v in model.named_buffers():
            v.copy_(buffers[k])
    model.eval()
    return out


def main(checkpoint: str = "dgtr/model/weights/dgtr_mini", dataset: str = "mini:test", n: int = 10) -> None:
    from bench.diagnose import load_cases
    from dgtr.data.specs import open_dataset
    from dgtr.learning.adapter import fit_cloud
    from dgtr.learning.registry import build_method

    torch.set_num_threads(2)
    method = build_method("dgtr", dict(checkpoint=checkpoint, tta=False))
    ds = open_dataset(dataset)
    cases = load_cases(ds, ds.codes[:n])
    clouds = torch.stack([fit_cloud(c.observation.points, method.n_points) for c in cases])
    print(f"{checkpoint} on the first {n} objects of {dataset}: gap to eval mode")
    print(f"{'in train mode':<22}{'palm (cm)':>10}{'rot (deg)':>10}")
    for name, (cm, deg) in gap_parts(method.model, clouds).items():
        print(f"{name:<22}{cm:>10.2f}{deg:>10.1f}")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(*a[:2], *(int(x) for x in a[2:3]))
