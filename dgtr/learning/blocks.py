"""Small network blocks shared by DGTR and the baselines."""
from __future__ import annotations

from torch import nn

__all__ = ["mlp"]


def mlp(widths: list[int], *, final_activation: bool = False) -> nn.Sequential:
    """``Linear`` layers between consecutive ``widths``, ReLU between them, and after the
    last one too when ``final_activation`` (a ReLU has no parameters, so the flag does not
    change the ``state_dict`` keys)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        if i:
            layers.append(nn.ReLU(inplace=True))
        layers.append(nn.Linear(a, b))
    if final_activation:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)
