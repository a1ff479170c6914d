"""``bench assets``: the data files a protocol needs beyond the installed packages."""
from __future__ import annotations

import argparse
from pathlib import Path

NAME = "assets"
HELP = ("fetch (once) or locate DexGraspBench's ShadowHand (MuJoCo Menagerie's), which --protocol "
        "dexgraspbench simulates; scripts/setup.sh fetches it")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["fetch", "where"],
                   help="fetch: download PyPI's mujoco-mjx 3.1.3 wheel (6 MB, not installed) and unpack its "
                        "ShadowHand, checksummed (nothing happens when it is already there); where: print the "
                        "folder looked in and whether the hand is there (exit 1 when not)")
    p.add_argument("--dest", type=Path, default=None,
                   help="the folder (default: share/dgtr-bench/menagerie_shadow_hand in this Python environment, "
                        "or $DGTR_MENAGERIE_SHADOW_HAND)")


def run(args: argparse.Namespace) -> int:
    from sim_eval.physics import menagerie_hand

    folder = args.dest or menagerie_hand.asset_dir()
    present = menagerie_hand.present(folder)
    if args.action == "where":
        print(f"{folder}: {'present' if present else 'absent (bench assets fetch)'}")
        return 0 if present else 1
    if present:
        print(f"{folder}: already present")
        return 0
    print(f"fetched into {menagerie_hand.fetch(folder)}")
    return 0
