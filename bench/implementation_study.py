"""The implementation-effects study of docs/implementation.md (tables and figures).

Runs the paper's two controllers on the single-link benchmark (nominal plant,
q_ld = sin t, 10 s) in the ideal loop and under sampled-data effects, prints
Markdown tables and writes the figures to docs/figures/. Every run uses compiled
dopri5 at rtol 1e-6, atol 1e-8 (the sampled loop's solver), ideal loop included,
so that the table compares loops, not solvers.

    python bench/implementation_study.py [--quick] [--figures docs/figures]

About a minute on 2 cores once compiled.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import fjrun
from fjrun.errors import SimulationError
from fjrun.simulation import simulate
from fjrun.spec import load_spec

PAPER = Path(fjrun.__file__).parent / "paper"
SOLVER = ["sim.method='dopri5'", "sim.rtol=1e-6", "sim.atol=1e-8"]
CTRLS = ("dsc", "proposed")


def imp(**kw) -> list[str]:
    out = []
    for k, v in kw.items():
        out.append(f"implementation.{k}={v!r}" if isinstance(v, str) else f"implementation.{k}={v}")
    return out


def run(ctrl: str, over: list[str], keep: bool = False):
    spec = load_spec(PAPER / f"paper-nominal-{ctrl}.toml", SOLVER + over)
    t0 = time.perf_counter()
    try:
        r = simulate(spec)
    except SimulationError as exc:
        return {"status": "failed", "reason": str(exc), "wall": time.perf_counter() - t0}
    out = {"status": r.status, **r.metrics, "wall": time.perf_counter() - t0}
    if keep:
        out["table"] = r.timeseries
    return out


def fmt(v, digits=4):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, str):
        return v
    return f"{v:.{digits}g}"


def row(name, res, cells=("itae", "max_ss_error", "peak_torque", "peak_torque_rate")):
    if res["status"] == "failed":
        why = res["reason"].split(" (")[0]
        return f"| {name} | failed: {why} |" + " |" * (len(cells) - 1)
    return f"| {name} | " + " | ".join(fmt(res.get(c)) for c in cells) + f" | {res['status']} |"


CASES = {
    "ideal (continuous)": [],
    "1 kHz": imp(rate_hz=1000),
    "500 Hz": imp(rate_hz=500),
    "200 Hz": imp(rate_hz=200),
    "1 kHz, exact discretisation": imp(rate_hz=1000, discretization="exact"),
    "1 kHz, 1 sample delay": imp(rate_hz=1000, delay_samples=1),
    "1 kHz, 4096-count encoders": imp(rate_hz=1000, link_counts=4096, motor_counts=4096),
    "1 kHz, 65536-count encoders": imp(rate_hz=1000, link_counts=65536, motor_counts=65536),
    "1 kHz, noise 1e-4 rad": imp(rate_hz=1000, link_noise=1e-4, motor_noise=1e-4),
    "1 kHz, noise 1e-3 rad": imp(rate_hz=1000, link_noise=1e-3, motor_noise=1e-3),
}


def main_table():
    print("\n## Effects, one at a time (Euler discretisation unless said)\n")
    for ctrl in CTRLS:
        print(f"\n### {ctrl}\n")
        print("| loop | ITAE | max ss error [rad] | peak torque [N m] | peak torque rate [N m/s] "
              "| status |")
        print("|---|---|---|---|---|---|")
        for name, over in CASES.items():
            print(row(name, run(ctrl, over)), flush=True)


def breaking_points():
    print("\n## Where each effect breaks each controller (ITAE; failed = state beyond "
          "sim.max_abs_state)\n")
    sweeps = {
        "rate [Hz] (euler)": ("rate_hz", [2000, 1000, 800, 600, 500, 400, 300, 200, 100], {}),
        "rate [Hz] (exact)": ("rate_hz", [2000, 1000, 500, 300, 200],
                              {"discretization": "exact"}),
        "delay [samples] at 1 kHz": ("delay_samples", [0, 1, 2, 3, 5, 10], {"rate_hz": 1000}),
        "encoder counts at 1 kHz": ("counts", [1024, 4096, 16384, 65536], {"rate_hz": 1000}),
        "noise std [rad] at 1 kHz": ("noise", [1e-5, 1e-4, 1e-3, 1e-2], {"rate_hz": 1000}),
    }
    curves = {}
    for label, (field, values, fixed) in sweeps.items():
        print(f"\n{label}\n")
        print("| value | " + " | ".join(f"{c} ITAE | {c} max ss error" for c in CTRLS) + " |")
        print("|---|" + "---|---|" * len(CTRLS))
        for v in values:
            kw = dict(fixed)
            if field == "counts":
                kw.update(link_counts=v, motor_counts=v)
            elif field == "noise":
                kw.update(link_noise=v, motor_noise=v)
            else:
                kw[field] = v
            cells = []
            for ctrl in CTRLS:
                r = run(ctrl, imp(**kw))
                curves.setdefault((label, ctrl), []).append((v, r.get("itae", math.nan)))
                if r["status"] == "failed":
                    cells += ["failed", "-"]
                else:
                    cells += [fmt(r["itae"]) + (" (diverged)" if r["status"] == "diverged" else ""),
                              fmt(r["max_ss_error"], 3)]
            print(f"| {v:g} | " + " | ".join(cells) + " |", flush=True)
    return curves


def repairs():
    print("\n## Making the proposed scheme run slower: DSC filter and torque-filter time "
          "constants alpha3 = alpha4 = tau_filter (Euler)\n")
    print("| rate [Hz] | alpha [ms] | ITAE | max ss error [rad] | peak torque [N m] | status |")
    print("|---|---|---|---|---|---|")
    for rate in (1000, 500, 200):
        for a in (1e-3, 2e-3, 5e-3, 1e-2):
            over = imp(rate_hz=rate) + [f"controller.alpha3={a}", f"controller.alpha4={a}",
                                        f"controller.tau_filter={a}"]
            r = run("proposed", over)
            cells = ("failed", "-", "-") if r["status"] == "failed" else (
                fmt(r["itae"]), fmt(r["max_ss_error"], 3), fmt(r["peak_torque"]))
            print(f"| {rate} | {a * 1e3:g} | " + " | ".join(cells) + f" | {r['status']} |",
                  flush=True)


def torque_limit():
    print("\n## A 200 N m torque limit, with and without smooth_start\n")
    print("| controller | loop | smooth_start [s] | ITAE | max abs error [rad] | "
          "at limit [%] | peak torque [N m] | status |")
    print("|---|---|---|---|---|---|---|---|")
    keep = {}
    for ctrl in CTRLS:
        for loop, over in (("ideal", []), ("1 kHz", imp(rate_hz=1000))):
            for T in (0.0, 1.0, 2.0):
                r = run(ctrl, over + ["plant.tau_max=200", f"reference.smooth_start={T}"],
                        keep=True)
                if r["status"] == "failed":
                    print(f"| {ctrl} | {loop} | {T:g} | failed | | | | |")
                    continue
                keep[(ctrl, loop, T)] = r.pop("table")
                print(f"| {ctrl} | {loop} | {T:g} | {fmt(r['itae'])} | "
                      f"{fmt(r['max_abs_error'], 3)} | {100 * r['torque_limit_fraction']:.1f} | "
                      f"{fmt(r['peak_torque'])} | {r['status']} |", flush=True)
    return keep


def figures(out: Path, curves, limited):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    for (label, ctrl), pts in curves.items():
        if not label.startswith("rate"):
            continue
        xs = [p[0] for p in pts if math.isfinite(p[1])]
        ys = [p[1] for p in pts if math.isfinite(p[1])]
        style = "-o" if "euler" in label else "--s"
        ax.loglog(xs, ys, style, label=f"{ctrl}, {label.split('(')[1][:-1]}")
    for ctrl, ideal in (("dsc", run("dsc", [])), ("proposed", run("proposed", []))):
        ax.axhline(ideal["itae"], color="gray", lw=0.8, ls=":")
        ax.text(2100, ideal["itae"], f"{ctrl} ideal", fontsize=7, va="bottom")
    ax.set_xlabel("controller sample rate [Hz]")
    ax.set_ylabel("ITAE (10 s)")
    ax.set_title("ITAE against sample rate (missing points: the loop diverged)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "implementation_itae_vs_rate.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, over in (("ideal", []), ("1 kHz", imp(rate_hz=1000)),
                       ("1 kHz, 4096 counts", imp(rate_hz=1000, link_counts=4096,
                                                  motor_counts=4096)),
                       ("1 kHz, noise 1e-3 rad", imp(rate_hz=1000, link_noise=1e-3,
                                                     motor_noise=1e-3))):
        tab = run("proposed", over, keep=True)["table"]
        ax.plot(tab.t, tab.e_1, lw=0.8, label=name)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tracking error e = q_l - q_ld [rad]")
    ax.set_ylim(-0.01, 0.01)
    ax.set_title("proposed scheme, single link: tracking error under effects")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "implementation_error_proposed.png", dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for ax, ctrl in zip(axes, CTRLS, strict=True):
        for T in (0.0, 1.0):
            tab = limited.get((ctrl, "1 kHz", T))
            if tab is None:
                continue
            ax.plot(tab.t, tab.q_link_1, lw=1, label=f"q_l, smooth_start = {T:g} s")
        tab = limited.get((ctrl, "1 kHz", 1.0))
        if tab is not None:
            ax.plot(tab.t, tab.q_ref_1, "k:", lw=1, label="q_r (smooth_start = 1 s)")
        ax.set_ylabel(f"{ctrl}: q [rad]")
        ax.set_ylim(-3, 3)
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_title("|tau| <= 200 N m, 1 kHz loop")
    axes[1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(out / "implementation_torque_limit.png", dpi=120)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--figures", type=Path, default=Path("docs/figures"))
    ap.add_argument("--no-figures", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    main_table()
    curves = breaking_points()
    repairs()
    limited = torque_limit()
    if not args.no_figures:
        figures(args.figures, curves, limited)
    print(f"\n(study wall time {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
