"""An experiment's table: its rows' summary.csv cells, its note, how it was made.

``table.csv``: one row per (run, seed, row) with the columns ``run, row, method`` (and
``seed`` when a run has several), the rows' ``tags``, the experiment's ``columns`` (as
summary.csv writes them), ``note``, ``folder`` (the run folder) and the provenance
columns ``command, commit, wall_s, quick`` (the same in every row). ``table.md``: the
same table (rounded as summary.md rounds), the note, each of the paper's directions
(:class:`~bench.experiment.spec.Expectation`) with whether this table agrees, the
trainings' folders and the provenance.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

from bench.experiment.spec import Experiment
from dgtr.errors import UsageError

__all__ = ["table_rows", "check_expectations", "write_table"]


def table_rows(exp: Experiment, folders: dict[tuple[str, int], Path]) -> list[dict]:
    """The table's rows from each run folder's ``summary.csv`` (``folders``: ``(run,
    seed) -> folder``)."""
    rows = []
    tags = _tag_names(exp)
    for run in exp.runs:
        for seed in run.seeds:
            folder = folders[run.name, seed]
            path = folder / "summary.csv"
            if not path.is_file():
                raise UsageError(f"run {run.name}: {path} is missing (the run did not finish)")
            with path.open() as f:
                summary = {r["method"]: r for r in csv.DictReader(f)}
            for row in run.rows:
                s = summary.get(row.label)
                if s is None:
                    raise UsageError(f"run {run.name}: {path} has no row {row.label!r} ({', '.join(summary)})")
                missing = [c for c in exp.columns if c not in s]
                if missing:
                    raise UsageError(f"run {run.name}: {path} has no column(s) {missing} "
                                     f"(bootstrap intervals need the run's bootstrap > 0)")
                out = dict(run=run.name, row=row.label, method=row.method)
                if len(run.seeds) > 1:
                    out["seed"] = seed
                out |= {t: row.tags.get(t, "") for t in tags}
                out |= {c: s[c] for c in exp.columns}
                out |= dict(note=row.note, folder=str(folder))
                rows.append(out)
    return rows


def _tag_names(exp: Experiment) -> list[str]:
    names = []
    for run in exp.runs:
        for row in run.rows:
            names += [t for t in row.tags if t not in names]
    return names


def _value(rows: list[dict], key: str, metric: str) -> float:
    """The mean over seeds of ``metric`` in row ``key`` (``RUN/LABEL``); NaN if empty."""
    run, _, label = key.partition("/")
    vals = []
    for r in rows:
        if r["run"] == run and r["row"] == label:
            try:
                vals.append(float(r[metric]))
            except (TypeError, ValueError):
                vals.append(math.nan)
    return sum(vals) / len(vals) if vals else math.nan


def check_expectations(exp: Experiment, rows: list[dict]) -> list[str]:
    """One line per :attr:`Experiment.expect`: the paper's direction, this table's two
    values and ``agrees`` / ``DISAGREES with the paper's direction`` / ``ties``."""
    from bench.summary import HIGHER_IS_BETTER

    lines = []
    for e in exp.expect:
        base = e.metric.removesuffix("_lo").removesuffix("_hi")
        higher = HIGHER_IS_BETTER.get(base, True)
        a, b = _value(rows, e.better, e.metric), _value(rows, e.worse, e.metric)
        if math.isnan(a) or math.isnan(b):
            verdict = "cannot be checked (an empty cell)"
        elif a == b:
            verdict = "ties (the paper has a difference)"
        elif (a > b) == higher:
            verdict = "agrees"
        else:
            verdict = "DISAGREES with the paper's direction"
        lines.append(f"paper: {e.better} better than {e.worse} on {e.metric} ({'higher' if higher else 'lower'} "
                     f"is better); here {a:.4g} vs {b:.4g}: {verdict}")
    return lines


def _md_cell(column: str, value) -> str:
    from bench.summary import TABLE1

    decimals = {c: nd for c, _, nd in TABLE1}
    base = column.removesuffix("_lo").removesuffix("_hi")
    if base in decimals and value not in ("", None):
        try:
            return f"{float(value):.{decimals[base]}f}"
        except ValueError:
            return str(value)
    return str(value)


def write_table(exp: Experiment, rows: list[dict], checks: list[str], out: Path, meta: dict) -> Path:
    """``out/table.csv`` and ``out/table.md`` (module doc); returns the Markdown's path."""
    from bench.summary import TABLE1

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    prov = dict(command=meta["command"], commit=meta["commit"], wall_s=meta["wall_s"], quick=meta["quick"])
    fields = list(rows[0]) + list(prov)
    with (out / "table.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows([r | prov for r in rows])
    headers = {c: h for c, h, _ in TABLE1}
    shown = [c for c in rows[0] if c not in ("folder", "note")] + ["note"]
    md = [f"# {exp.name}: {exp.description}", ""]
    if exp.paper:
        md += [f"The paper's {exp.paper}.", ""]
    if meta["quick"]:
        md += ["**Quick form** (`--quick`): a few training steps, one object per run, two grasps per row. "
               "Its numbers show that the experiment runs, not what it finds.", ""]
    md += ["| " + " | ".join(headers.get(c, c) for c in shown) + " |", "|" + "---|" * len(shown)]
    md += ["| " + " | ".join(_md_cell(c, r[c]) for c in shown) + " |" for r in rows]
    md.append("")
    if exp.note:
        md += [exp.note.strip(), ""]
    if checks:
        md += ["The paper's directions:", ""] + [f"- {line}" for line in checks] + [""]
    if meta["trainings"]:
        md += ["Trainings (cached by config hash): "
               + ", ".join(f"{n} `{p}`" for n, p in meta["trainings"].items()) + ".", ""]
    md += [f"Made by `{meta['command']}` at commit {meta['commit']}, {meta['wall_s']:.0f} s wall "
           "(the runs' folders: the table's `folder` column in table.csv).", ""]
    (out / "table.md").write_text("\n".join(md))
    return out / "table.md"
