"""The paper's metrics under the choices it leaves open, measured with fjrun: the
steady-state window, gain variants and evaluation-side variants of ITAE on the
single-link experiments (docs/reproduction.md, "Steady-state window sensitivity"
and "Reproduction notes re-measured").

    python bench/paper_metric_variants.py       # markdown tables on stdout (about a minute)

Prints a markdown table of ITAE and the maximum steady-state error for windows
starting at T = 0.5 .. 8 s, one row per run (DSC and the proposed scheme as stated
and with gain variants, nominal and robust); then lists of the nominal DSC run's
ITAE under other readings of the evaluation (degrees, ms, IAE, ISE, a later start,
g = 9.8, filters started at zero, a 0.1 ms grid) and what a sustained 0.0018 rad
error adds to ITAE. Every number is computed by fjrun: one simulation per variant,
then the stored metrics and, for other windows, fjrun.metrics.compute_metrics on
the same table.
"""

from __future__ import annotations

from importlib import resources

import numpy as np

from fjrun.metrics import compute_metrics
from fjrun.simulation import simulate
from fjrun.spec import load_spec

PAPER = resources.files("fjrun.paper")
WINDOWS = (0.5, 0.75, 0.76, 1.0, 2.0, 5.0, 8.0)


def run(scenario: str, controller: str, overrides: list[str]):
    return simulate(load_spec(PAPER / f"paper-{scenario}-{controller}.toml", overrides))


def main() -> None:
    cases = [
        ("DSC as stated, nominal", "nominal", "dsc", []),
        ("DSC, alpha2 = 0.1, nominal", "nominal", "dsc", ["controller.alpha2=0.1"]),
        ("proposed (KP 100, KD 20), nominal", "nominal", "proposed", []),
        ("proposed, KP 72, KD 17, nominal", "nominal", "proposed",
         ["controller.kp=72.0", "controller.kd=17.0"]),
        ("DSC as stated, robust", "robust", "dsc", []),
        ("proposed (KP 100, KD 20), robust", "robust", "proposed", []),
    ]
    results = [(label, run(s, c, o)) for label, s, c, o in cases]
    print("## Window sensitivity: max |e| over t >= T [rad]\n")
    print("| run | ITAE | " + " | ".join(f"T = {w:g} s" for w in WINDOWS) + " |")
    print("|---|---|" + "---|" * len(WINDOWS))
    for label, r in results:
        cells = [f"{compute_metrics(r.timeseries, w)['max_ss_error']:.4g}" for w in WINDOWS]
        print(f"| {label} | {r.metrics['itae']:.4g} | " + " | ".join(cells) + " |")

    print("\n## DSC as stated: readings of the evaluation (nominal) \n")
    r = results[0][1]
    tb = r.timeseries
    t, e = tb["t"].to_numpy(), tb["e_1"].to_numpy()
    variants = {
        "ITAE, trapezoid on the 1 ms grid (fjrun)": r.metrics["itae"],
        "ITAE with e in degrees": float(np.trapezoid(t * np.abs(np.degrees(e)), t)),
        "IAE (no t weight)": r.metrics["iae"],
        "ITAE over t >= 0.75 s only": float(np.trapezoid((t * np.abs(e))[t >= 0.75], t[t >= 0.75])),
        "ITAE with t in ms": float(np.trapezoid(t * 1e3 * np.abs(e), t)),
        "ISE": r.metrics["ise"],
    }
    for k, v in variants.items():
        print(f"- {k}: {v:.4g}")
    for label, ov in (("g = 9.8", ["plant.g=9.8"]), ("filters start at 0",
                                                      ["controller.filter_init=zero"]),
                      ("dt_out 0.1 ms", ["sim.dt_out=0.0001"])):
        m = run("nominal", "dsc", ov).metrics
        print(f"- {label}: ITAE {m['itae']:.4g}, max ss |e| (t >= 5 s) {m['max_ss_error']:.4g}")

    print("\n## A sustained steady error of 0.0018 rad from 0.75 s to 10 s adds to ITAE\n")
    a, t0, t1 = 0.0018, 0.75, 10.0
    const = a * (t1**2 - t0**2) / 2
    print(f"- constant |e| = a: a (t1^2 - t0^2) / 2 = {const:.4g}")
    print(f"- sinusoid of amplitude a (mean |e| = 2a/pi): {const * 2 / np.pi:.4g}")


if __name__ == "__main__":
    main()
