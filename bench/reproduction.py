"""Numbers for docs/reproduction.md: the paper table in both readings, the ablation,
and how the proposed controller's results move with the choices the paper leaves open.

    python bench/reproduction.py            # prints markdown tables (about 1-2 min)
"""

from __future__ import annotations

import sys
from importlib import resources

from fjrun.errors import SimulationError
from fjrun.simulation import simulate
from fjrun.spec import load_spec

PAPER = resources.files("fjrun.paper")


def run(scenario: str, controller: str, overrides: list[str]) -> dict | None:
    spec = load_spec(PAPER / f"paper-{scenario}-{controller}.toml", overrides)
    try:
        return simulate(spec).metrics
    except SimulationError as exc:
        return {"failed": str(exc)}


def fmt(m: dict | None, key: str) -> str:
    if m is None or "failed" in m:
        return "failed"
    return f"{m[key]:.4g}"


def main() -> None:
    print("## Paper table, both readings and the ablation\n")
    print("| scenario | controller | variant | ITAE | max abs error | max ss error | "
          "rms ss error | peak torque |")
    print("|---|---|---|---|---|---|---|---|")
    variants = [
        ("dsc", "paper gains (full state)", []),
        ("proposed", "surrogate (default, velocity-free)", []),
        ("proposed", "true velocities (not implementable)",
         ["controller.adaptation_error=\"true\""]),
        ("proposed", "surrogate, networks off", ["controller.rbf.enabled=false"]),
    ]
    for scen in ("nominal", "robust"):
        for ctrl, label, ov in variants:
            m = run(scen, ctrl, ov)
            print(f"| {scen} | {ctrl} | {label} | {fmt(m, 'itae')} | {fmt(m, 'max_abs_error')} |"
                  f" {fmt(m, 'max_ss_error')} | {fmt(m, 'rms_ss_error')} |"
                  f" {fmt(m, 'peak_torque')} |")
        sys.stdout.flush()

    print("\n## Sensitivity of the proposed controller to the open choices\n")
    print("Each row changes one setting from the defaults.\n")
    print("| setting | nominal ITAE | nominal max ss error | robust ITAE | robust max ss error |")
    print("|---|---|---|---|---|")
    rows = [("defaults", [])]
    rows += [(f"kp={kp}, kd={kd}", [f"controller.kp={kp}", f"controller.kd={kd}"])
             for kp, kd in ((25, 10), (100, 20), (400, 40), (900, 60))]
    rows += [(f"rbf.nodes={n}", [f"controller.rbf.nodes={n}"]) for n in (3, 7, 9)]
    rows += [(f"rbf.width={w}", [f"controller.rbf.width={w}"]) for w in (2, 5, 20)]
    rows += [("rbf.span=2 on every input", ["controller.rbf.span=2.0"])]
    rows += [("rbf.layout=grid, nodes=3", ["controller.rbf.layout=\"grid\"",
                                            "controller.rbf.nodes=3"])]
    rows += [(f"tau_filter={tf}", [f"controller.tau_filter={tf}"]) for tf in (1e-4, 1e-2)]
    rows += [("g=9.8", ["plant.g=9.8"])]
    rows += [("sim.dt_out=1e-4 (finer ITAE grid)", ["sim.dt_out=1e-4"])]
    for label, ov in rows:
        a = run("nominal", "proposed", ov)
        b = run("robust", "proposed", ov)
        print(f"| {label} | {fmt(a, 'itae')} | {fmt(a, 'max_ss_error')} | {fmt(b, 'itae')} |"
              f" {fmt(b, 'max_ss_error')} |")
        sys.stdout.flush()

    print("\n## DSC baseline: choices that move its numbers\n")
    print("| setting | nominal ITAE | nominal max ss error | robust ITAE | robust max ss error |")
    print("|---|---|---|---|---|")
    for label, ov in [("defaults", []), ("g=9.8", ["plant.g=9.8"]),
                      ("sim.dt_out=1e-4", ["sim.dt_out=1e-4"]),
                      ("steady window from 8 s", ["metrics.steady_state_from=8.0"])]:
        a = run("nominal", "dsc", ov)
        b = run("robust", "dsc", ov)
        print(f"| {label} | {fmt(a, 'itae')} | {fmt(a, 'max_ss_error')} | {fmt(b, 'itae')} |"
              f" {fmt(b, 'max_ss_error')} |")


if __name__ == "__main__":
    main()
