"""Sweep summaries: statistics per controller and metric over a sweep's catalog rows
(fjrun.sweep)."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

__all__ = ["summarise", "SUMMARY_METRICS"]

SUMMARY_METRICS = ("itae", "max_ss_error", "peak_torque")


def summarise(catalog_df, sweep: str | None = None,
              metrics: Iterable[str] = SUMMARY_METRICS):
    """Per controller and metric: n, failed, mean, std, p5, p50, p95, worst.

    ``catalog_df`` is a store catalog (``Store.catalog()``); ``sweep`` keeps the
    rows of one sweep (the ``sweep`` column, the base spec's name); by default
    every row with a non-empty ``sweep`` is used. ``worst`` is the largest value
    (every summarised metric is lower-is-better); ``std`` is the sample standard
    deviation (ddof = 1); percentiles use numpy's linear interpolation. Failed
    runs are counted in ``failed`` and left out of the statistics; diverged runs
    (tracking error beyond metrics.error_bound) are counted in ``diverged`` and
    kept in the statistics (their metrics are real).

    A sweep's rows are every run recorded under its name: when the spec, or an
    fjrun version that changes run ids, changed between sweeps into the same
    store, both generations are summarised together. Use one store per
    generation, or filter the catalog first (e.g. on ``git_commit``).
    """
    import pandas as pd

    cols = ["controller", "metric", "n", "failed", "diverged", "mean", "std", "p5", "p50", "p95",
            "worst"]
    df = catalog_df
    if "sweep" in df.columns:
        df = df[df["sweep"] == sweep] if sweep is not None else df[
            df["sweep"].fillna("").astype(str) != ""]
    rows = []
    for ctrl, g in df.groupby("controller", sort=True):
        ok = g[g["status"].isin(("ok", "diverged"))]
        n_failed = int((~g["status"].isin(("ok", "diverged"))).sum())
        n_div = int((g["status"] == "diverged").sum())
        for m in metrics:
            v = ok[m].to_numpy(dtype=float) if m in ok.columns else np.array([])
            v = v[np.isfinite(v)]
            if v.size == 0:
                rows.append({"controller": ctrl, "metric": m, "n": 0, "failed": n_failed,
                             "diverged": n_div, **{k: math.nan for k in cols[5:]}})
                continue
            rows.append({
                "controller": ctrl, "metric": m, "n": int(v.size), "failed": n_failed,
                "diverged": n_div, "mean": float(v.mean()),
                "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
                "p5": float(np.percentile(v, 5)), "p50": float(np.percentile(v, 50)),
                "p95": float(np.percentile(v, 95)), "worst": float(v.max()),
            })
    return pd.DataFrame(rows, columns=cols)
