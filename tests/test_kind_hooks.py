"""Kind-specific behaviour lives on the kind's module: the generic modules never
compare against a built-in kind's name (they read the module's optional hooks
through fjrun.blocks.registry.controller_hook), and the hooks give what the generic
code used to spell out."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
import pytest

from fjrun.blocks import registry

ROOT = Path(__file__).resolve().parents[1] / "fjrun"
# a kind's own code: the blocks (and the registry), the plants' dynamics, and the
# proposed controller's helpers (imported through its hooks)
OWN = ("blocks/", "dynamics/", "stability.py", "checks.py")
# names that are not kinds but spell like one: the paper benchmark's other name
ALLOWED = {("cli.py", 'BENCHMARK_ALIASES = {"single-link": "paper"}')}


def _patterns():
    kinds = sorted({k for st in registry.STAGES for k in st.builtin_kinds}, key=len,
                   reverse=True)
    alternatives = "|".join(re.escape(k) for k in kinds)
    q = r"""["'](?:""" + alternatives + r""")["']"""
    return [
        re.compile(r"[=!]=\s*" + q),  # kind == "proposed"
        re.compile(q + r"\s*[=!]="),  # "proposed" == kind
        re.compile(r"\bin\s*[\(\[\{][^\n]*?" + q),  # kind in ("proposed", ...)
        re.compile(r"(?:^|[\{,])\s*" + q + r"\s*:"),  # {"proposed": ...}: a table per kind
        re.compile(r"\.get\(\s*(?:\([^)]*)?" + q),  # table.get("dsc"), .get((s, "dsc"))
    ]


def test_generic_modules_never_test_a_kind_name():
    pats = _patterns()
    hits = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(OWN):
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if re.search(r"\bfor\b", code) and not re.search(r"[=!]=", code):
                code = ""  # iterating over a tuple is not a test
            if (rel, line.strip()) in ALLOWED:
                continue
            if any(p.search(code) for p in pats):
                hits.append(f"fjrun/{rel}:{i}: {line.strip()}")
    assert not hits, "kind names tested in generic modules (use a hook on the kind's " \
        "module, fjrun.blocks.registry.controller_hook):\n" + "\n".join(hits)


def test_the_scan_finds_a_kind_test():
    pats = _patterns()
    for line in ('if kind == "proposed":', "if 'dsc' != c:", 'if c in ("pd", "x"):',
                 'order = {"proposed": 0, "dsc": 1}', 'by.get("dsc")', 'by.get((s, "dsc"))',
                 '    "pd": ("kp", "kd"),'):
        assert any(p.search(line) for p in pats), line
    assert not any(p.search('if controllers == ["proposed-vs-dsc"]:') for p in pats)


def test_hooks_give_what_the_generic_modules_spelled_out():
    hook = registry.controller_hook
    assert registry.figure_order("proposed") == 0 and registry.figure_order("dsc") == 1
    assert registry.figure_order("pd") == 2 and registry.figure_order("no-such-kind") == 2
    assert hook("no-such-kind", "FIGURES", ()) == ()
    from fjrun.tuned import GAINS, tuned_gains

    assert GAINS == tuned_gains() == {
        "dsc": ("eta1", "eta2", "eta3", "eta4"),
        "proposed": ("h1", "kappa_l", "h3", "kappa_r", "eta3", "eta4", "kp", "kd"),
        "pd": ("kp", "kd"),
        "backstepping": ("c1", "c2", "c3", "c4"),
        "cf-backstepping": ("k1", "k2", "k3", "k4"),
        "singular-perturbation": ("kp", "kd", "kv"),
    }
    assert [f[1] for f in hook("proposed", "FIGURES")] == [
        "link_velocity_observer_error", "motor_velocity_observer_error"]
    legend = hook("proposed", "legend_label")
    assert legend("surrogate") is None and legend("") is None
    assert legend("true") == "proposed, true reading"


def test_metrics_from_the_kinds_own_columns():
    from fjrun.metrics import compute_metrics

    t = [0.0, 0.5, 1.0]
    table = pd.DataFrame({"t": t, "e_1": [0.0] * 3, "tau_1": [1.0] * 3,
                          "proposed.adapt_margin": [3.0, 0.5, 2.0],
                          "proposed.adapt_margin_mode_1": [2.0, 0.4, 1.0],
                          "dsc.x2f_1": [0.0] * 3})
    m = compute_metrics(table, 0.5)
    assert m["adapt_margin_min"] == 0.5 and m["adapt_margin_min_1"] == 0.4
    assert "adapt_margin_min" not in compute_metrics(table.drop(
        columns=["proposed.adapt_margin", "proposed.adapt_margin_mode_1"]), 0.5)


@pytest.mark.parametrize("kind, adaptation, text", [
    ("proposed", "true", "q_l, q_r (+ true velocities in adaptation: not implementable)"),
    ("proposed", "surrogate", "q_l, q_r"),
    ("open-loop", None, "none"),
])
def test_measures_text(kind, adaptation, text):
    from fjrun.benchmark import measures_of
    from fjrun.spec import spec_from_dict

    ctrl = {"kind": kind}
    if adaptation is not None:
        ctrl["adaptation_error"] = adaptation
    spec = spec_from_dict({"name": "hooks", "controller": ctrl})
    assert measures_of(spec.controller) == text
