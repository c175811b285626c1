"""Tracking metrics, computed from a stored time-series table.

ITAE = integral of t |e(t)| dt with e = q_link - q_ref, trapezoid rule on the
output grid, summed over joints (per joint as ``itae_1`` ...). The steady-state
window is t >= steady_state_from (default t_end / 2). e uses the true link
position (never the measured one) and the reference actually tracked (the
blended one under ``reference.smooth_start``), on the full output grid.

Actuator metrics, per joint and overall:

- ``control_effort``: integral of tau^2 dt [N^2 m^2 s] (sum over joints);
- ``torque_limit_fraction``: fraction of [0, t_end] with |tau_i| >= tau_max_i
  (within 1e-9 relative; 0 without a limit; per joint against that joint's limit,
  ``plant.tau_max`` a number or one value per joint; overall the largest over joints);
- ``peak_torque_ratio``: max |tau_i| / tau_max_i (only with a limit; overall the
  largest over joints: 1 means the actuator saturated);
- ``peak_torque_rate``: max |tau(t_{j+1}) - tau(t_j)| / max(t_{j+1} - t_j, h)
  [N m/s] (largest over joints), h the sample period of a sampled-data run (0 for
  the continuous loop), so that a held torque's jump counts as a change over one
  sample period, the quantity a rate limiter bounds.

Joint limits, per joint and overall (the largest over joints), where the plant
gives them (a URDF arm's ``<limit velocity>`` and position limits):

- ``velocity_limit_fraction``: fraction of [0, t_end] with |dq_link_i| > v_max_i;
- ``position_limit_fraction``: fraction of [0, t_end] with q_link_i outside
  [lower_i, upper_i].

A controller kind's own metrics, from its module's ``run_metrics`` hook: the
proposed controller's surrogate adaptation loop (fjrun.stability), where its
margin is stored: ``adapt_margin_min`` the smallest exact (coupled) margin along the
run, ``adapt_margin_min_k`` that of mode k (k = 1 the weakest at each instant).

In a sampled-data run the torque is held from each sample, so these integrals
take the value at the left end of each output interval (exact when every sample
instant is an output time, i.e. dt_out divides 1 / rate_hz); otherwise the
trapezoid rule.
"""

from __future__ import annotations

import numpy as np

__all__ = ["compute_metrics", "metrics_of", "METRIC_KEYS"]

METRIC_KEYS = (
    "itae", "iae", "ise", "max_abs_error", "max_ss_error", "rms_ss_error", "peak_torque",
    "control_effort", "torque_limit_fraction", "peak_torque_rate",
)
AT_LIMIT_RTOL = 1e-9


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def _left(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(y[:-1] * np.diff(t)))


def _own_metrics(table) -> dict[str, float]:
    """The metrics a controller kind computes of its own columns (``KIND.name``): its
    module's run_metrics(table) hook, for each kind that has columns in the table."""
    from fjrun.blocks.registry import controller_hook

    kinds = dict.fromkeys(str(c).split(".", 1)[0] for c in table.columns if "." in str(c))
    out: dict[str, float] = {}
    for kind in kinds:
        fn = controller_hook(kind, "run_metrics")
        if fn is not None:
            out.update(fn(table))
    return out


def metrics_of(table, spec) -> dict[str, float]:
    """compute_metrics with the settings a spec gives (fjrun.spec.Experiment)."""
    imp = spec.implementation
    h = 1.0 / imp.rate_hz if imp is not None and imp.sampled else 0.0
    limits = getattr(spec.plant, "joint_limits", None)
    return compute_metrics(table, spec.steady_state_from, tau_max=spec.plant.tau_max,
                           sample_period=h, joint_limits=limits() if limits else None)


def _limits(tau_max, n: int) -> np.ndarray | None:
    """The torque limit of each of the n joints (a number applies to every joint)."""
    if tau_max is None:
        return None
    lim = np.atleast_1d(np.asarray(tau_max, dtype=np.float64))
    if lim.size == 1:
        return np.full(n, float(lim[0]))
    if lim.size != n:
        raise ValueError(f"plant.tau_max: expected {n} values (one per joint), got {lim.size}")
    return lim


def compute_metrics(table, steady_state_from: float,
                    tau_max: float | list[float] | None = None,
                    sample_period: float = 0.0,
                    joint_limits: dict | None = None) -> dict[str, float]:
    """Metrics of a table with columns ``t``, ``e_i``, ``tau_i`` (i = 1..n).

    ``tau_max``: the actuator limit, a number or one per joint (None: none);
    ``sample_period``: 1 / rate_hz of a sampled-data run (held torque), 0 for the
    continuous loop; ``joint_limits``: {"velocity", "lower", "upper"} per joint (inf:
    none), for the limit fractions (tables with ``q_link_i``, ``dq_link_i``).
    """
    t = np.asarray(table["t"], dtype=np.float64)
    limits = _limits(tau_max, sum(1 for c in table.columns if c.startswith("e_")
                                  and c[2:].isdigit()))
    dt = np.diff(t)
    span = float(t[-1] - t[0])
    held = sample_period > 0.0
    integral = _left if held else _trapz
    n = sum(1 for c in table.columns if c.startswith("e_") and c[2:].isdigit())
    ss = t >= steady_state_from - 1e-12
    out: dict[str, float] = {}
    extra = ("peak_torque_ratio", "velocity_limit_fraction", "position_limit_fraction")
    per: dict[str, list[float]] = {key: [] for key in (*METRIC_KEYS, *extra)}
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
            "control_effort": integral(tau * tau, t),
            "torque_limit_fraction": (
                integral((np.abs(tau) >= limits[i - 1] * (1.0 - AT_LIMIT_RTOL))
                         .astype(np.float64), t) / span
                if limits is not None and span > 0 else 0.0),
            "peak_torque_rate": float(np.max(np.abs(np.diff(tau)) / np.maximum(dt, sample_period)))
            if dt.size else 0.0,
        }
        if limits is not None:
            vals["peak_torque_ratio"] = vals["peak_torque"] / limits[i - 1]
        if joint_limits is not None and span > 0 and f"q_link_{i}" in table.columns:
            q = np.asarray(table[f"q_link_{i}"], dtype=np.float64)
            dq = np.asarray(table[f"dq_link_{i}"], dtype=np.float64)
            vmax = float(joint_limits["velocity"][i - 1])
            lo, hi = float(joint_limits["lower"][i - 1]), float(joint_limits["upper"][i - 1])
            vals["velocity_limit_fraction"] = _trapz((np.abs(dq) > vmax).astype(np.float64),
                                                     t) / span
            vals["position_limit_fraction"] = _trapz(((q < lo) | (q > hi)).astype(np.float64),
                                                     t) / span
        for key, v in vals.items():
            out[f"{key}_{i}"] = float(v)
            per[key].append(float(v))
    for key in ("itae", "iae", "ise", "control_effort"):
        out[key] = float(sum(per[key]))
    for key in ("max_abs_error", "max_ss_error", "peak_torque", "torque_limit_fraction",
                "peak_torque_rate"):
        out[key] = float(max(per[key]))
    for key in extra:
        if per[key]:
            out[key] = float(max(per[key]))
    out["rms_ss_error"] = float(np.sqrt(np.mean(np.square(per["rms_ss_error"]))))
    out.update(_own_metrics(table))
    return {k: out[k] for k in (*METRIC_KEYS, *sorted(set(out) - set(METRIC_KEYS)))}
