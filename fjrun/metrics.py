"""Tracking metrics, computed from a stored time-series table.

ITAE = integral of t |e(t)| dt with e = q_link - q_ref, trapezoid rule on the
output grid, summed over joints (per joint as ``itae_1`` ...). The steady-state
window is t >= steady_state_from (default t_end / 2).
"""

from __future__ import annotations

import numpy as np

__all__ = ["compute_metrics", "METRIC_KEYS"]

METRIC_KEYS = (
    "itae", "iae", "ise", "max_abs_error", "max_ss_error", "rms_ss_error", "peak_torque",
)


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def compute_metrics(table, steady_state_from: float) -> dict[str, float]:
    """Metrics of a table with columns ``t``, ``e_i``, ``tau_i`` (i = 1..n)."""
    t = np.asarray(table["t"], dtype=np.float64)
    n = sum(1 for c in table.columns if c.startswith("e_") and c[2:].isdigit())
    ss = t >= steady_state_from - 1e-12
    out: dict[str, float] = {}
    per: dict[str, list[float]] = {key: [] for key in METRIC_KEYS}
    for i in range(1, n + 1):
        e = np.asarray(table[f"e_{i}"], dtype=np.float64)
        ae = np.abs(e)
        tau = np.asarray(table[f"tau_{i}"], dtype=np.float64)
        vals = {
            "itae": _trapz(t * ae, t),
            "iae": _trapz(ae, t),
            "ise": _trapz(e * e, t),
            "max_abs_error": float(ae.max()),
            "max_ss_error": float(ae[ss].max()) if ss.any() else float("nan"),
            "rms_ss_error": float(np.sqrt(np.mean(e[ss] ** 2))) if ss.any() else float("nan"),
            "peak_torque": float(np.abs(tau).max()),
        }
        for key, v in vals.items():
            out[f"{key}_{i}"] = v
            per[key].append(v)
    for key in ("itae", "iae", "ise"):
        out[key] = float(sum(per[key]))
    for key in ("max_abs_error", "max_ss_error", "peak_torque"):
        out[key] = float(max(per[key]))
    out["rms_ss_error"] = float(np.sqrt(np.mean(np.square(per["rms_ss_error"]))))
    # the surrogate adaptation loop's stability margin (fjrun.stability), where stored
    margins = [c for c in table.columns if c.startswith("proposed.adapt_margin_")]
    for c in margins:
        out[f"adapt_margin_min_{c.rsplit('_', 1)[1]}"] = float(np.min(table[c]))
    if margins:
        out["adapt_margin_min"] = float(min(out[f"adapt_margin_min_{c.rsplit('_', 1)[1]}"]
                                            for c in margins))
    return {k: out[k] for k in (*METRIC_KEYS, *sorted(set(out) - set(METRIC_KEYS)))}
