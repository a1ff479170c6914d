"""Paired yield check: re-synthesise mini train objects with the current code, the same
settings and the same initial hands (round 0: the seeds are per object), and compare
with the round-0 outcome the bundled mini build stored (dgtr/data/mini/synthesis.csv.gz).

    python scripts/paired_yield.py proc-box-000 proc-mug-000 ...   (one thread; run two at once on 2 cores)

Prints one line per object (validated now, validated in the stored build, of 64) and the total.
"""
import csv
import dataclasses
import gzip
import json
import sys

import torch

from dgtr.data.mini import MINI_ROOT
from dgtr.synthesis.mini import MINI_SETTINGS
from dgtr.synthesis.pipeline import ObjectJob, synthesize_object

torch.set_num_threads(1)
by_code = {o["code"]: o for o in json.loads((MINI_ROOT / "manifest.json").read_text())["objects"]}
stored: dict[str, int] = {}
with gzip.open(MINI_ROOT / "synthesis.csv.gz", "rt") as f:
    for r in csv.DictReader(f):
        if r["round"] == "0":
            stored[r["object"]] = stored.get(r["object"], 0) + int(r["success_all"])
settings = dataclasses.replace(MINI_SETTINGS, max_rounds=1)
now_total = then_total = 0
for code in sys.argv[1:]:
    o = by_code[code]
    out = synthesize_object(ObjectJob(code, o["source"], o["scale"]), settings)
    now, then = int(out["success_all"].sum()), stored[code]
    now_total, then_total = now_total + now, then_total + then
    print(f"{code} | now {now} | stored {then} | of {len(out['success_all'])}", flush=True)
print(f"total | now {now_total} | stored {then_total}")
