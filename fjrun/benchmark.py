"""Any set of controllers on one benchmark: ``fjrun compare pd backstepping ...``.

A benchmark is a plant with its scenarios (nominal, robust), each a packaged
experiment file whose plant, disturbances, reference, solver and metric
settings every controller shares; only the controller table differs. A
controller is named by its kind (default gains, the module's documented
defaults), optionally with settings: ``pd:kp=80,kd=12`` (values are TOML
literals). On the paper's benchmark the paper's own files are used for
``proposed`` and ``dsc``, so those runs are the ones ``fjrun compare
proposed-vs-dsc`` stores (and are reused).
"""

from __future__ import annotations

import tomllib
from importlib import resources
from typing import Any

from fjrun.errors import SpecError

__all__ = ["BENCHMARKS", "parse_controller", "benchmark_specs", "run_set", "set_rows",
           "measures_of", "render_set"]

# benchmark -> (package, file pattern with {scenario} and {kind}, scenarios,
# the controller kind whose file is the base for every other kind)
BENCHMARKS: dict[str, dict[str, Any]] = {
    "paper": {
        "package": "fjrun.paper",
        "pattern": "paper-{scenario}-{kind}.toml",
        "scenarios": ("nominal", "robust"),
        "own_files": ("proposed", "dsc"),
        "base_kind": "dsc",
        "description": "Jia (2023) single-link arm (58), q_ld = sin t, 10 s",
    },
    "two-link": {
        "package": "fjrun.paper",
        "pattern": "two-link-{scenario}-{kind}.toml",
        "scenarios": ("nominal", "robust"),
        "own_files": ("proposed", "dsc"),
        "base_kind": "dsc",
        "description": "planar two-link Pelican arm with elastic joints (docs/multijoint.md)",
    },
    "panda": {
        "package": "fjrun.paper",
        "pattern": "panda-{kind}.toml",
        "scenarios": ("nominal",),
        "own_files": ("proposed", "dsc"),
        "base_kind": "dsc",
        "description": "Franka Panda, seven elastic joints (URDF, docs/multijoint.md)",
    },
}
BENCHMARKS["single-link"] = BENCHMARKS["paper"]  # the name used before the multi-joint arms

SET_COLUMNS = ["scenario", "controller", "measures", "status", "itae", "max_abs_error",
               "max_ss_error", "rms_ss_error", "peak_torque", "itae_ratio_to_best"]
SET_LABELS = {
    "scenario": "scenario", "controller": "controller", "measures": "measures",
    "status": "run", "itae": "ITAE", "max_abs_error": "max|e|", "max_ss_error": "ss|e|",
    "rms_ss_error": "ss rms", "peak_torque": "peak|τ|", "itae_ratio_to_best": "ITAE/best",
}
SIGNAL_SHORT = {"q_link": "q_l", "dq_link": "dq_l", "q_motor": "q_r", "dq_motor": "dq_r"}


def _kinds() -> tuple[str, ...]:
    from fjrun.spec import CONTROLLER_KINDS

    return tuple(CONTROLLER_KINDS)


def parse_controller(text: str) -> tuple[str, dict[str, Any]]:
    """``kind`` or ``kind:key=value,key=value`` -> (kind, settings)."""
    kind, _, rest = text.partition(":")
    kind = kind.strip()
    kinds = _kinds()
    if kind not in kinds:
        from fjrun.spec_messages import closest

        close = closest(kind, kinds)
        hint = f" (did you mean {close!r}?)" if close else ""
        raise SpecError(f"controller {kind!r}: unknown kind{hint}; known: {', '.join(kinds)}")
    settings: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise SpecError(f"controller {text!r}: expected kind:key=value,... (got {item!r})")
        try:
            settings[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            settings[key.strip()] = value.strip()
    return kind, settings


def _read(package: str, name: str) -> dict[str, Any]:
    path = resources.files(package) / name
    return tomllib.loads(path.read_text(encoding="utf-8"))


def benchmark_specs(controllers: list[str], benchmark: str, scenarios: tuple[str, ...],
                    overrides: list[str] | None = None):
    """Validated specs, one per (scenario, controller): [(scenario, label, spec)].

    Raises SpecError (nothing run) for an unknown benchmark, scenario or kind,
    or any setting the controller's spec model refuses.
    """
    from fjrun.spec import spec_from_dict

    if benchmark not in BENCHMARKS:
        raise SpecError(f"--benchmark: {benchmark!r} is not one of {', '.join(BENCHMARKS)}")
    bench = BENCHMARKS[benchmark]
    for s in scenarios:
        if s not in bench["scenarios"]:
            raise SpecError(f"--scenario: {s!r} is not one of "
                            f"{', '.join(bench['scenarios'])}, all ({benchmark})")
    if not controllers:
        raise SpecError("compare: name at least one controller kind")
    parsed = [(text, *parse_controller(text)) for text in controllers]
    labels = [text for text, _, _ in parsed]
    dup = {x for x in labels if labels.count(x) > 1}
    if dup:
        raise SpecError(f"controller {sorted(dup)[0]!r} named twice")
    out = []
    for s in scenarios:
        for text, kind, settings in parsed:
            own = kind in bench["own_files"]
            data = _read(bench["package"], bench["pattern"].format(
                scenario=s, kind=kind if own else bench["base_kind"]))
            if not own or settings:
                data["controller"] = {**(data["controller"] if own else {}), "kind": kind,
                                      **settings}
                data["name"] = bench["pattern"].format(scenario=s, kind=kind).removesuffix(
                    ".toml") + ("" if not settings else "-" + _slug(settings))
                data.pop("description", None)
            try:
                spec = spec_from_dict(data, overrides)
            except SpecError as exc:
                raise SpecError(f"controller {text!r} ({s}): {exc}") from None
            out.append((s, text, spec))
    return out


def _slug(settings: dict[str, Any]) -> str:
    return ",".join(f"{k}={v}" for k, v in settings.items())


def run_set(specs, store) -> list[tuple[str, str, Any, str | None]]:
    """Run (or reuse) each spec; [(scenario, label, SimResult or spec, failure reason)]."""
    from fjrun.errors import SimulationError
    from fjrun.simulation import simulate

    out = []
    for s, label, spec in specs:
        try:
            out.append((s, label, simulate(spec, store), None))
        except SimulationError as exc:
            out.append((s, label, spec, str(exc)))
    return out


def measures_of(ctrl) -> str:
    """What the controller (a validated controller spec) receives from the plant,
    e.g. 'q_l, q_r' (velocity-free): the module's measures_text(ctrl) where it says
    one, else its MEASURES, else from whether it measures velocities."""
    from fjrun.blocks import registry

    mod = registry.CONTROLLERS.module(ctrl.kind)
    text = getattr(mod, "measures_text", None)
    text = text(ctrl) if text is not None else None
    if text is not None:
        return text
    names = getattr(mod, "MEASURES", None)
    if names is None:
        fn = getattr(mod, "measures_velocity", None)
        vel = fn(ctrl) if fn is not None else getattr(mod, "MEASURES_VELOCITY", False)
        names = ("q_link", "dq_link", "q_motor", "dq_motor") if vel else ("q_link", "q_motor")
    return ", ".join(SIGNAL_SHORT.get(n, n) for n in names) or "none"


def set_rows(results) -> list[dict[str, Any]]:
    """One JSON-ready row per (scenario, controller), with ITAE over the scenario's best."""
    rows = []
    for s, label, r, reason in results:
        spec = r.spec if reason is None else r
        row = {
            "scenario": s, "controller": label, "kind": spec.controller.kind,
            "measures": measures_of(spec.controller),
            # the stored status: a run whose error left metrics.error_bound is 'diverged'
            # (a run reused from the store, 'cached', is 'ok' here)
            "name": spec.name, "status": "failed" if reason is not None
            else "diverged" if r.status == "diverged" else "ok",
            "run_id": r.run_id if reason is None else None,
            "path": r.path if reason is None else None,
            "metrics": dict(r.metrics) if reason is None else {},
        }
        if reason is None and r.status == "diverged":
            reason = (f"max |e| = {r.metrics['max_abs_error']:.4g} rad > metrics.error_bound"
                      f" = {spec.metrics.error_bound:.4g} rad (stored as {r.run_id})")
        if reason is not None:
            row["reason"] = reason
        rows.append(row)
    for s in {r["scenario"] for r in rows}:
        here = [r for r in rows if r["scenario"] == s and r["metrics"]]
        # the best of the runs that stayed within the bound; a diverged run gets its ratio too
        best = min((r["metrics"]["itae"] for r in here if r["status"] == "ok"), default=None)
        for r in here:
            r["itae_ratio_to_best"] = (r["metrics"]["itae"] / best) if best else None
    return rows


def render_set(rows: list[dict[str, Any]], benchmark: str, fmt: str, console) -> None:
    """Print the table (or JSON) of ``set_rows``."""
    import json

    from fjrun.tables import FORMATS, format_table

    if fmt not in FORMATS:
        raise SpecError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    if fmt == "json":
        print(json.dumps({"benchmark": benchmark, "runs": rows}, indent=2, allow_nan=True))
        return
    flat = []
    for r in rows:
        m = r["metrics"]
        flat.append({"scenario": r["scenario"], "controller": r["controller"],
                     "measures": r["measures"], "status": r["status"],
                     **{k: m.get(k) for k in SET_COLUMNS[4:-1]},
                     "itae_ratio_to_best": r.get("itae_ratio_to_best")})
    title = f"{benchmark}: {BENCHMARKS[benchmark]['description']}"
    out = format_table(SET_COLUMNS, flat, fmt, title=title, labels=SET_LABELS)
    if fmt == "table":
        console.print(out)
        console.print("measures: the signals the controller receives (q_l, dq_l link position "
                      "and velocity, q_r, dq_r motor); ss = t >= metrics.steady_state_from")
        for r in rows:
            if r["status"] != "ok":
                console.print(f"{r['scenario']} {r['controller']}: {r['status']}: "
                              f"{r.get('reason')}")
    else:
        print(out)
