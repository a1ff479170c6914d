"""DexGraspBench's own evaluator beside `--protocol dexgraspbench`, grasp by grasp (issue 27).

Three steps; the first and last run in this project's environment, the middle one in a
Python that can import DexGraspBench's requirements (its code is run, never copied):

    # 1. a bench run's predictions -> DexGraspBench's input files (objects + grasps)
    python scripts/dexgraspbench_side_by_side.py export RUN_DIR WORK_DIR [--method gt] [--jitter-mm J]
    # 2. DexGraspBench's src/main.py task=eval on them, in this process
    PYTHONPATH=SITE python scripts/dexgraspbench_side_by_side.py evaluate DGB_DIR WORK_DIR [--workers N]
    # 3. the confusion table: DexGraspBench's succ_flag against a run's success_all
    python scripts/dexgraspbench_side_by_side.py compare WORK_DIR|VERDICTS.csv RUN_DIR [--method gt] [--list] [--save CSV]
    # DexGraspBench against itself (e.g. grasps exported with --jitter-mm)
    python scripts/dexgraspbench_side_by_side.py agree WORK_DIR|VERDICTS.csv WORK_DIR|VERDICTS.csv

Set-up of step 2 (sim_eval/physics/README.md, "dexgraspbench against DexGraspBench"):
DGB_DIR is a DexGraspBench checkout (JYChen18/DexGraspBench, main branch) whose
``third_party/mujoco_menagerie/shadow_hand/assets`` holds MuJoCo Menagerie's ShadowHand
meshes; SITE a ``pip install --target`` folder with its pinned versions (mujoco 3.3.2,
numpy 1.26.4) and hydra-core, omegaconf, transforms3d, qpsolvers, clarabel, imageio,
scikit-learn.

The mapping (step 1), as DexGraspBench's own converters do it:
- Joints: :func:`sim_eval.physics.menagerie_hand.joint_map` (the same map the
  ``dexgraspbench`` protocol simulates with; checked by forward kinematics in
  ``tests/test_menagerie_hand.py``).
- Frames: the two palms' frames coincide; Menagerie's hand root (the body DexGraspBench
  welds to its mocap) sits 0.034 m below its palm along the palm's z
  (``ROOT_BELOW_PALM``), the offset DexGraspBench's BODex converter removes for its
  ShadowHand.
- The closing: DexGraspBench's DexGraspNet converter (its ``baseline`` branch):
  pre-grasp = joints x 0.9, squeeze = joints x 1.1, the palm pose unchanged.
- The object: its convex pieces at unit scale as ``urdf/meshes/convex_piece_*.obj``, and
  ``info/simplified.json`` with the pieces' summed volume (DexGraspBench sets the density
  from it so that the object weighs its fixed 0.1 kg).
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import runpy
import sys
import types
from pathlib import Path

import numpy as np

PREGRASP_FACTOR, SQUEEZE_FACTOR = 0.9, 1.1  # DexGraspBench's DexGraspNet converter
BORDER_DEG, NEAR_DEG = 15.0, 3.0  # the rotation limit of both; "borderline" is within NEAR_DEG of it


def to_dexgraspbench(rotation: np.ndarray, translation: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """DexGraspNet grasps ``rotation (B, 3, 3), translation (B, 3), joints (B, 22)`` (palm
    in the object frame) -> DexGraspBench's ``grasp_qpos (B, 29)``: root position, root
    quaternion (w, x, y, z), Menagerie joints."""
    import torch

    from dgtr.geometry.rotations import matrix_to_quaternion
    from sim_eval.physics.menagerie_hand import ROOT_BELOW_PALM, joint_map
    perm, sign = joint_map()
    quat = matrix_to_quaternion(torch.as_tensor(rotation, dtype=torch.float64)).numpy()
    root = translation - rotation @ np.array([0.0, 0.0, ROOT_BELOW_PALM])
    return np.concatenate([root, quat, sign * joints[:, perm]], axis=1)


def export(run_dir: Path, work: Path, method: str, jitter_mm: float = 0.0, seed: int = 0) -> int:
    from dgtr.data.dexgraspnet import DexGraspNetDataset
    from dgtr.objects.convex import split_decomposed
    manifest = json.loads((run_dir / "manifest.json").read_text())
    spec = str(manifest.get("dataset", ""))
    if not spec.startswith("dexgraspnet:"):
        sys.exit(f"export: {run_dir} scored {spec!r}; a dexgraspnet:ROOT dataset is needed (its meshes)")
    ds = DexGraspNetDataset(manifest.get("dataset_root") or spec.split(":", 1)[1])
    pred = run_dir / "predictions" / method
    files = sorted(pred.glob("*.npz"))
    if not files:
        sys.exit(f"export: no predictions in {pred}")
    n = 0
    for f in files:
        code = f.stem
        obj = (work / "objects" / code).resolve()
        (obj / "urdf" / "meshes").mkdir(parents=True, exist_ok=True)
        (obj / "info").mkdir(exist_ok=True)
        pieces = split_decomposed(ds.mesh_path(code))
        for i, p in enumerate(pieces):
            p.export(obj / "urdf" / "meshes" / f"convex_piece_{i:03d}.obj")
        volume = float(sum(p.volume for p in pieces))
        (obj / "info" / "simplified.json").write_text(json.dumps({"mass": volume, "density": 1.0, "scale": 1.0}))
        z = np.load(f)
        t = z["translation"]
        if jitter_mm > 0:  # the palm moved by jitter_mm in a random direction: the verdicts' sensitivity
            rng = np.random.default_rng([seed, len(t)])
            u = rng.normal(size=t.shape)
            t = t + jitter_mm * 1e-3 * u / np.linalg.norm(u, axis=1, keepdims=True)
        grasp = to_dexgraspbench(z["rotation"], t, z["joints"])
        out = work / "output" / "dgn_shadow" / "graspdata" / code
        out.mkdir(parents=True, exist_ok=True)
        for k in range(len(grasp)):  # the file name is the run's grasp_index
            pre, squeeze = grasp[k].copy(), grasp[k].copy()
            pre[7:] *= PREGRASP_FACTOR
            squeeze[7:] *= SQUEEZE_FACTOR
            np.save(out / f"{k:05d}.npy", dict(obj_path=str(obj), obj_scale=float(z["scale"][k]),
                                               obj_pose=np.array([0.0, 0, 0, 1, 0, 0, 0]), pregrasp_qpos=pre,
                                               grasp_qpos=grasp[k], squeeze_qpos=squeeze), allow_pickle=True)
        n += len(grasp)
        print(f"{code}: {len(grasp)} grasps, {len(pieces)} pieces")
    print(f"wrote {n} grasps under {work / 'output' / 'dgn_shadow' / 'graspdata'}")
    return 0


def evaluate(dgb: Path, work: Path, workers: int) -> int:
    """Run DexGraspBench's ``src/main.py task=eval`` (its hydra entry point) on WORK's
    grasps. Its USD visualiser is imported by ``task/__init__`` but not used by ``eval``;
    it is stubbed so that usd-core need not be installed."""
    if not (dgb / "src" / "main.py").is_file():
        sys.exit(f"evaluate: {dgb} is not a DexGraspBench checkout (no src/main.py)")
    stub = types.ModuleType("util.usd_helper")
    stub.UsdHelper = stub.Material = None
    sys.modules["util.usd_helper"] = stub
    sys.path.insert(0, str(dgb / "src"))
    save = (work / "output" / "dgn_shadow").resolve()
    os.chdir(dgb)
    sys.argv = [str(dgb / "src" / "main.py"), "task=eval", "hand=shadow", "exp_name=dgn", f"n_worker={workers}",
                "task.analytic_fc_metrics=null", f"save_dir={save}"]
    runpy.run_path(sys.argv[0], run_name="__main__")
    return 0


def read_verdicts(source: Path):
    """DexGraspBench's verdicts as a DataFrame (``object, grasp_index, succ_flag,
    delta_pos_m, delta_angle_deg, gated``): from a WORK_DIR's ``evaluation/*.npy`` or from
    a CSV that :func:`compare` saved."""
    import pandas as pd
    if source.is_file():
        return pd.read_csv(source)
    rows = []
    for f in sorted(glob.glob(str(source / "output" / "dgn_shadow" / "evaluation" / "*" / "*.npy"))):
        d = np.load(f, allow_pickle=True).item()
        rows.append(dict(object=Path(f).parent.name, grasp_index=int(Path(f).stem), succ_flag=int(bool(d["succ_flag"])),
                         delta_pos_m=float(d["delta_pos"]), delta_angle_deg=float(d["delta_angle"]),
                         gated=int(float(d["delta_pos"]) >= 100)))  # its gate returns 100, 100
    if not rows:
        sys.exit(f"compare: no DexGraspBench evaluations under {source}")
    return pd.DataFrame(rows)


def compare(work: Path, run_dir: Path, method: str, listing: bool, save: Path | None = None) -> int:
    import pandas as pd
    verdicts = read_verdicts(work)
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        verdicts.to_csv(save, index=False, float_format="%.6g")
        print(f"wrote {save}")
    ev = {(r.object, int(r.grasp_index)): r for r in verdicts.itertuples()}
    g = pd.read_csv(run_dir / "grasps.csv")
    g = g[g["method"] == method]
    keys = list(zip(g["object"], g["grasp_index"]))
    have = [k in ev for k in keys]
    g = g[have].copy()
    if g.empty:
        sys.exit("compare: no grasp of the run was evaluated by DexGraspBench")
    g["dgb"] = [bool(ev[k].succ_flag) for k in zip(g["object"], g["grasp_index"])]
    g["dgb_gated"] = [bool(ev[k].gated) for k in zip(g["object"], g["grasp_index"])]
    g["ours"] = g["success_all"].astype(bool)
    n = len(g)
    rate = (g["dgb"] == g["ours"]).mean()
    print(f"{n} grasps ({n} of {len(keys)} in the run), agreement {100 * rate:.1f}%")
    print(f"success_all: DexGraspBench {100 * g['dgb'].mean():.1f}%, ours {100 * g['ours'].mean():.1f}%")
    print("\n                 ours held   ours failed")
    for lab, m in (("DGB held  ", g["dgb"]), ("DGB failed", ~g["dgb"])):
        print(f"  {lab}      {int((m & g['ours']).sum()):6d}      {int((m & ~g['ours']).sum()):6d}")
    gated = g["dgb_gated"]
    print(f"\nDexGraspBench's penetration gate (hand-object or hand-hand deeper than 1 cm at the "
          f"pre-grasp) failed {int(gated.sum())}; ours failed {int((g['reason'] == 'penetration').sum())} at its gate")
    print("\nper object:")
    for obj, o in g.groupby("object"):
        print(f"  {obj[:40]:40s} {len(o):4d} grasps  agree {100 * (o['dgb'] == o['ours']).mean():5.1f}%  "
              f"DGB {100 * o['dgb'].mean():5.1f}%  ours {100 * o['ours'].mean():5.1f}%")
    dirs = ["+x", "-x", "+y", "-y", "+z", "-z"]
    differ = g[g["dgb"] != g["ours"]]
    ours_rot = differ[[f"rot_deg_{d}" for d in dirs]].max(axis=1)  # our largest over the six
    dgb_rot = np.array([ev[k].delta_angle_deg for k in zip(differ["object"], differ["grasp_index"])])
    near = (np.abs(ours_rot.to_numpy() - BORDER_DEG) < NEAR_DEG) | (np.abs(dgb_rot - BORDER_DEG) < NEAR_DEG)
    print(f"\n{len(differ)} disagree; {int(near.sum())} of them borderline (a rotation within {NEAR_DEG:g} deg of "
          f"the {BORDER_DEG:g} deg limit: DexGraspBench's where it stopped, or our largest of the six)")
    if listing:
        for _, r in differ.iterrows():
            e = ev[(r["object"], r["grasp_index"])]
            held = "".join(str(int(r[f"held_{d}"])) for d in dirs)
            rot = np.nanmax([r[f"rot_deg_{d}"] for d in dirs])
            disp = np.nanmax([r[f"disp_m_{d}"] for d in dirs])
            print(f"{r['object'][:12]} {r['scale']:.2f} {r['grasp_index']:4d}  DGB {'held' if r['dgb'] else 'fail'} "
                  f"moved {e.delta_pos_m:.3f} m {e.delta_angle_deg:6.1f} deg | ours held {held} "
                  f"moved {disp:.3f} m {rot:6.1f} deg {r['reason'] if isinstance(r['reason'], str) else ''}")
    return 0


def agree(a: Path, b: Path) -> int:
    """DexGraspBench against DexGraspBench: two verdict sources (work folders or CSVs), e.g.
    the grasps as given and the same grasps with ``export --jitter-mm``."""
    x, y = read_verdicts(a), read_verdicts(b)
    both = x.merge(y, on=["object", "grasp_index"], suffixes=("_a", "_b"))
    same = (both["succ_flag_a"] == both["succ_flag_b"]).mean()
    print(f"{len(both)} grasps in both; the same verdict on {100 * same:.1f}%; success "
          f"{100 * both['succ_flag_a'].mean():.1f}% and {100 * both['succ_flag_b'].mean():.1f}%")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="step", required=True)
    e = sub.add_parser("export", help="a bench run's predictions -> DexGraspBench's input files")
    e.add_argument("run_dir", type=Path)
    e.add_argument("work", type=Path)
    e.add_argument("--method", default="gt")
    e.add_argument("--jitter-mm", type=float, default=0.0,
                   help="move each palm this far in a random direction (DexGraspBench against itself: how "
                        "much of its verdict a sub-millimetre change decides)")
    e.add_argument("--seed", type=int, default=0, help="the jitter's seed")
    v = sub.add_parser("evaluate", help="DexGraspBench's task=eval on the exported grasps")
    v.add_argument("dgb", type=Path)
    v.add_argument("work", type=Path)
    v.add_argument("--workers", type=int, default=1)
    c = sub.add_parser("compare", help="per-grasp agreement and the confusion table")
    c.add_argument("work", type=Path, help="WORK_DIR (DexGraspBench's evaluation files) or a verdict CSV "
                                          "that --save wrote")
    c.add_argument("run_dir", type=Path)
    c.add_argument("--method", default="gt")
    c.add_argument("--list", action="store_true", help="print every disagreement")
    c.add_argument("--save", type=Path, default=None, help="also write DexGraspBench's verdicts to this CSV")
    s = sub.add_parser("agree", help="DexGraspBench against itself: two verdict sources")
    s.add_argument("a", type=Path)
    s.add_argument("b", type=Path)
    a = p.parse_args(argv)
    if a.step == "export":
        return export(a.run_dir, a.work, a.method, a.jitter_mm, a.seed)
    if a.step == "evaluate":
        return evaluate(a.dgb.resolve(), a.work.resolve(), a.workers)
    if a.step == "agree":
        return agree(a.a, a.b)
    return compare(a.work, a.run_dir, a.method, a.list, a.save)


if __name__ == "__main__":
    sys.exit(main())
