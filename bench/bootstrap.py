"""Error bars: bootstrap-over-objects intervals for a run's summary, and the paired
differences to the best method that :mod:`bench.leaderboard` marks.

**What is resampled: objects.** The benchmark's sample is its objects; a method's grasps
on one object share the object, its observation and one draw of the method, so they are
not independent, and resampling grasps would make the intervals too narrow. Replicate
``b`` draws the run's ``O`` objects (its ``objects.csv`` codes, sorted) with replacement:
``counts[b, o]`` times object ``o`` (:func:`resample_counts`, multinomial, seeded). One
draw serves every method of the run, and every run of a leaderboard (their objects are
the same), so two methods are always compared on the same resampled objects.

**How a replicate's metric is computed: as** :func:`bench.summary.summarise` **computes it on
the resampled tables** (the drawn objects' rows, an object drawn twice counted twice). Each
metric of :data:`BOOTSTRAP_METRICS` is, by :data:`bench.summary.POOLED_OVER`, a weighted
mean of per-object values: ``q1``, ``eta_np``, ``eta_tb``, ``success_any``, ``success_all``
are means over the method's grasps, so object ``o`` enters with the value
:func:`~bench.summary.summarise` gives its grasps alone and a weight of its grasp count;
``delta_t`` is a set-diversity of the object's grasps computed per object (``objects.csv``)
and averaged over the method's objects (one with no grasps counts, with 0), so it enters
with its own ``delta_t`` and a weight of 1. Resampling objects keeps each object's grasp
set whole, so no ``delta_t`` is recomputed from grasps: only the average over objects
changes. All replicates, methods and metrics are then one product::

    value[b, r, k] = sum_o counts[b, o] * weights[r, o, k] * values[r, o, k]
                     / sum_o counts[b, o] * weights[r, o, k]

(:func:`replicates`; ``tests/test_bootstrap.py`` checks it against ``summarise`` on
explicitly resampled tables.) A replicate that draws only objects without grasps has no
grasp-pooled value (NaN, as ``summarise`` would give) and is left out of the percentiles.

**The interval**: the percentile bootstrap, the 2.5th and 97.5th percentiles of the
replicates (:data:`CONFIDENCE` = 0.95, :func:`percentile_interval`).
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench.summary import HIGHER_IS_BETTER, POOLED_OVER, read_tables, run_title, summarise, write_summary, \
    write_summary_md
from dgtr.errors import DataError, UsageError

__all__ = ["BOOTSTRAP_METRICS", "CONFIDENCE", "ObjectValues", "object_values", "resample_counts", "replicates",
           "percentile_interval", "add_intervals", "difference_to_best", "interval_note", "bootstrap_run",
           "bootstrap_record"]

#: the metrics that get intervals (summary.csv column names), each in :data:`bench.summary.POOLED_OVER`
BOOTSTRAP_METRICS = ("success_any", "success_all", "eta_np", "eta_tb", "q1", "delta_t")
CONFIDENCE = 0.95


@dataclass(frozen=True)
class ObjectValues:
    """Per-object values of ``R`` rows (methods; a leaderboard's (run, method) rows) on the
    same ``O`` objects, one slot per metric of :data:`BOOTSTRAP_METRICS` (``K``).

    ``codes``: ``(O,)`` object codes; ``values``: ``(R, O, K)`` each metric on the object
    alone (0 where its weight is 0); ``weights``: ``(R, O, K)`` the object's weight in the
    row's metric (its grasp count or its object-row count, :data:`bench.summary.POOLED_OVER`;
    0 where the row has no such object or no grasps on it)."""

    codes: list
    values: np.ndarray
    weights: np.ndarray

    @staticmethod
    def stack(parts: list[ObjectValues]) -> ObjectValues:
        """The rows of ``parts`` (each on the same codes), in order."""
        if any(list(p.codes) != list(parts[0].codes) for p in parts):
            raise ValueError("ObjectValues.stack: the parts are on different objects")
        return ObjectValues(parts[0].codes, np.concatenate([p.values for p in parts]),
                            np.concatenate([p.weights for p in parts]))


def object_values(grasps: pd.DataFrame, objects: pd.DataFrame, methods: list[str], *,
                  codes: list | None = None) -> ObjectValues:
    """The per-object values of ``methods`` from a run's tables (``grasps.csv``,
    ``objects.csv``), each one :func:`bench.summary.summarise` of one (method, object).
    ``codes``: the objects, in order (default: ``objects``' codes, sorted)."""
    codes = sorted(set(objects["object"])) if codes is None else list(codes)
    grasps_of = dict(tuple(grasps.groupby(["method", "object"], sort=False)))
    rows_of = dict(tuple(objects.groupby(["method", "object"], sort=False)))
    no_grasps = grasps.iloc[:0]
    shape = (len(methods), len(codes), len(BOOTSTRAP_METRICS))
    values, weights = np.zeros(shape), np.zeros(shape)
    for i, m in enumerate(methods):
        for j, code in enumerate(codes):
            o = rows_of.get((m, code))
            if o is None:  # the method has no row for the object: it weighs nothing
                continue
            (row,) = summarise(grasps_of.get((m, code), no_grasps), o, protocol="", methods=[m])
            for k, metric in enumerate(BOOTSTRAP_METRICS):
                w = row["n_grasps"] if POOLED_OVER[metric] == "grasps" else row["n_objects"]
                if w:
                    values[i, j, k], weights[i, j, k] = row[metric], w
    return ObjectValues(codes, values, weights)


def resample_counts(n_objects: int, n: int, seed: int) -> np.ndarray:
    """``(n, n_objects)`` int: how many times each of ``n`` replicates draws each object
    (``n_objects`` draws with replacement, so each row sums to ``n_objects``)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise UsageError(f"bootstrap: expected a positive number of replicates, got {n!r}")
    if n_objects < 1:
        raise DataError("bootstrap: no objects to resample")
    rng = np.random.default_rng(seed)
    return rng.multinomial(n_objects, np.full(n_objects, 1.0 / n_objects), size=n)


def replicates(ov: ObjectValues, counts: np.ndarray) -> np.ndarray:
    """``(B, R, K)``: each replicate's metrics, from ``counts`` ``(B, O)`` (the module doc's
    product; NaN where a replicate weighs nothing)."""
    n_obj = len(ov.codes)
    if counts.ndim != 2 or counts.shape[1] != n_obj:
        raise ValueError(f"replicates: counts must be (B, {n_obj}), got {counts.shape}")
    n_rows, _, n_metrics = ov.values.shape

    def by_object(a):  # (R, O, K) -> (O, R*K)
        return a.transpose(1, 0, 2).reshape(n_obj, n_rows * n_metrics)

    c = counts.astype(np.float64)
    num = (c @ by_object(ov.weights * ov.values)).reshape(-1, n_rows, n_metrics)  # (B, R, K)
    den = (c @ by_object(ov.weights)).reshape(-1, n_rows, n_metrics)  # (B, R, K)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def percentile_interval(samples: np.ndarray, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """``samples`` ``(B, ...)`` -> ``(lo, hi)``, each ``(...)``: the ``(1 - confidence) / 2``
    and ``(1 + confidence) / 2`` quantiles over the replicates, NaN replicates left out
    (NaN where all are)."""
    tail = 50.0 * (1.0 - confidence)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN slice gives NaN, which is what we want
        lo, hi = np.nanpercentile(samples, [tail, 100.0 - tail], axis=0)
    return lo, hi


def add_intervals(rows: list[dict], grasps: pd.DataFrame, objects: pd.DataFrame, *, n: int,
                  seed: int) -> list[dict]:
    """``rows`` (:func:`bench.summary.summarise`'s, one per method, of these tables) with
    ``<metric>_lo`` and ``<metric>_hi`` for each metric of :data:`BOOTSTRAP_METRICS`."""
    ov = object_values(grasps, objects, [r["method"] for r in rows])
    lo, hi = percentile_interval(replicates(ov, resample_counts(len(ov.codes), n, seed)))  # (R, K) each
    out = []
    for i, r in enumerate(rows):
        bounds = {}
        for k, metric in enumerate(BOOTSTRAP_METRICS):
            bounds[f"{metric}_lo"], bounds[f"{metric}_hi"] = float(lo[i, k]), float(hi[i, k])
        out.append(dict(r, **bounds))
    return out


def difference_to_best(samples: np.ndarray, point: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paired bootstrap of each row's difference to the best row, metric by metric.

    ``samples``: ``(B, R, K)`` replicates of :data:`BOOTSTRAP_METRICS` from one shared
    ``counts`` draw; ``point``: ``(R, K)`` the rows' point estimates, which pick the best
    row of each metric (direction: :data:`bench.summary.HIGHER_IS_BETTER`; on a tie the
    first). Returns ``lo``, ``hi`` ``(R, K)``: the percentile interval of
    ``row - best`` over the replicates, and ``marks`` ``(R, K)`` str: ``best``;
    ``inside`` when 0 lies in that interval (the difference is within the bootstrap's
    noise); ``outside`` when it does not; ``""`` when the row or the metric has no value."""
    _, n_rows, n_metrics = samples.shape
    diff = np.full_like(samples, np.nan)
    best = np.full(n_metrics, -1)
    for k, metric in enumerate(BOOTSTRAP_METRICS[:n_metrics]):
        col = point[:, k]
        if np.isfinite(col).any():
            best[k] = int(np.nanargmax(col) if HIGHER_IS_BETTER[metric] else np.nanargmin(col))
            diff[:, :, k] = samples[:, :, k] - samples[:, best[k], k][:, None]  # (B, R)
    lo, hi = percentile_interval(diff)
    known = np.isfinite(point) & np.isfinite(lo) & np.isfinite(hi)  # (R, K)
    marks = np.where(known, np.where((lo <= 0) & (hi >= 0), "inside", "outside"), "").astype(object)
    for k in range(n_metrics):
        if best[k] >= 0:
            marks[best[k], k] = "best"
    return lo, hi, marks


def interval_note(n: int, seed: int) -> str:
    """The legend of a summary.md with intervals."""
    return (f"[lo, hi]: {100 * CONFIDENCE:g}% percentile bootstrap interval over objects ({n} replicates, seed "
            f"{seed}; bench/bootstrap.py), for {', '.join(BOOTSTRAP_METRICS)}.")


def bootstrap_run(out: str | Path, *, n: int, seed: int | None = None) -> list[dict]:
    """Add intervals to the finished run at ``out`` from its tables alone (no simulation):
    rewrite ``summary.md`` and ``summary.csv`` with them and record ``bootstrap`` (``n``,
    ``seed``, confidence, metrics) in ``manifest.json``. ``seed``: default the run's own.
    Returns the summary rows. The tables are not touched, and the point estimates are
    recomputed from them as :mod:`bench.run` computes them."""
    from bench.journal import atomic_write_text

    out = Path(out)
    for name in ("manifest.json", "grasps.csv", "objects.csv", "summary.csv"):
        if not (out / name).is_file():
            raise DataError(f"{out}: not a finished bench run (no {name})")
    try:
        manifest = json.loads((out / "manifest.json").read_text())
        grasps, objects = read_tables(out)
    except (ValueError, UnicodeDecodeError, pd.errors.ParserError) as e:
        raise DataError(f"{out}: unreadable run ({' '.join(str(e).split())})") from None
    seed = int(manifest.get("seed", 0)) if seed is None else seed
    protocol = (manifest.get("protocol") or {}).get("name", "?")
    labels = [m["label"] for m in manifest.get("methods", [])] or None
    rows = add_intervals(summarise(grasps, objects, protocol=protocol, methods=labels), grasps, objects, n=n,
                         seed=seed)
    title = run_title(manifest["dataset"], protocol, len(manifest.get("objects", []))) if "dataset" in manifest \
        else None
    write_summary_md(out / "summary.md", rows, title=title, note=interval_note(n, seed))
    write_summary(out / "summary.csv", rows)
    manifest["bootstrap"] = bootstrap_record(n, seed)
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=2, default=str) + "\n")
    return rows


def bootstrap_record(n: int, seed: int) -> dict:
    """``manifest.json``'s ``bootstrap``: how the intervals were made."""
    return dict(n=n, seed=seed, confidence=CONFIDENCE, resampled="objects", metrics=list(BOOTSTRAP_METRICS))
