"""A grasp's outcome as a tile label and colour, from its row of a run's ``grasps.csv``.

    outcome_of({"held_+x": "1", ..., "reason": ""})   # -> ("held 6/6", "#1a9850")

``grasps.csv`` has, per grasp, ``held_<dir>`` (0/1 for the six directions) and one
``reason``: ``""`` when held in all six, else the reason of its first failed direction
(:attr:`sim_eval.physics.hold.HoldResult.grasp_reason`). So a label such as
``"held 4/6, slipped −z +x"`` lists every failed direction under that one reason.
"""
from __future__ import annotations

from typing import Mapping

from sim_eval.physics.protocol import DIRECTION_NAMES

__all__ = ["outcome_of", "COLOURS", "REASON_WORDS", "category_of", "pretty_direction"]

#: tile colour per outcome category
COLOURS = {"held": "#1a9850", "some": "#f39c12", "none": "#d73027", "penetration": "#7b3294",
           "invalid_input": "#808080", "budget": "#404040"}
#: how a failure reason reads on a tile
REASON_WORDS = {"slipped": "slipped", "lost_contact": "lost contact", "unstable": "unstable", "budget": "budget"}


def pretty_direction(d: str) -> str:
    """``"-z"`` -> ``"−z"`` (a real minus sign)."""
    return d.replace("-", "\u2212")


def _held(row: Mapping, d: str) -> bool:
    key = f"held_{d}"
    if key not in row:
        raise KeyError(f"row: expected a grasps.csv row with column {key!r}; got columns {sorted(row)}")
    return str(row[key]).strip() in ("1", "True", "true")


def category_of(row: Mapping) -> str:
    """One of :data:`COLOURS`' keys for a ``grasps.csv`` row."""
    reason = str(row.get("reason", "") or "").strip()
    if reason in ("penetration", "invalid_input", "budget"):
        return reason
    n = sum(_held(row, d) for d in DIRECTION_NAMES)
    return "held" if n == len(DIRECTION_NAMES) else "some" if n else "none"


def outcome_of(row: Mapping) -> tuple[str, str]:
    """``(label, hex colour)`` of a ``grasps.csv`` row (a dict of its columns, as
    :class:`csv.DictReader` gives them): ``"held 6/6"``; ``"held 4/6, slipped −z +x"``;
    ``"held 0/6, slipped in all 6"``;
    ``"penetration gate"`` (refused before simulation); ``"invalid input"``; ``"not
    judged (budget)"``."""
    cat = category_of(row)
    if cat == "penetration":
        return "penetration gate", COLOURS[cat]
    if cat == "invalid_input":
        return "invalid input", COLOURS[cat]
    if cat == "budget":
        return "not judged (budget)", COLOURS[cat]
    held = [_held(row, d) for d in DIRECTION_NAMES]
    n = sum(held)
    label = f"held {n}/{len(held)}"
    if cat != "held":
        reason = str(row.get("reason", "") or "").strip()
        word = REASON_WORDS.get(reason, reason or "failed")
        failed = [pretty_direction(d) for d, h in zip(DIRECTION_NAMES, held) if not h]
        label += f", {word} " + ("in all 6" if n == 0 else " ".join(failed))
    return label, COLOURS[cat]
