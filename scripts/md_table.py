"""Print rows of bench run summaries as one markdown table (the README's layout).

    python scripts/md_table.py RUN_DIR[:METHOD,...] ...

Each argument is a `bench run` folder, optionally with the methods (its labels) to take
from it, in that order; the table has one row per method: n_grasps, Q1, Pen (cm), hand
depth (cm), eta_np, eta_tb, success_any, success_all, delta_t, delta_r, delta_q.
"""
from __future__ import annotations

import csv
import sys
from pathlib import Path

COLS = [("n_grasps", "{:.0f}"), ("q1", "{:.3f}"), ("pen_cm", "{:.2f}"), ("hand_depth_cm", "{:.2f}"),
        ("eta_np", "{:.2f}"), ("eta_tb", "{:.2f}"), ("success_any", "{:.2f}"), ("success_all", "{:.2f}"),
        ("delta_t", "{:.2f}"), ("delta_r", "{:.2f}"), ("delta_q", "{:.2f}")]


def main(args: list[str]) -> None:
    print("| method | n_grasps | Q1 | Pen (cm) | hand depth (cm) | η_np | η_tb | success_any | success_all | δt | δr | δq |")
    print("|---|" + "---|" * len(COLS))
    for arg in args:
        folder, _, labels = arg.partition(":")
        rows = {r["method"]: r for r in csv.DictReader((Path(folder) / "summary.csv").open())}
        for label in labels.split(",") if labels else list(rows):
            r = rows[label]
            print(f"| {label} | " + " | ".join(fmt.format(float(r[c])) for c, fmt in COLS) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
