"""fjrun leaderboard: one command tunes, stresses and writes the page."""

from __future__ import annotations

import math

import pytest

from fjrun.cli import main

pytest.importorskip("optuna")


def cli(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def _tables(text: str) -> dict[str, list[dict[str, str]]]:
    """Section title -> rows of its markdown table (header -> cell)."""
    out: dict[str, list[dict[str, str]]] = {}
    title, header = None, None
    for line in text.splitlines():
        if line.startswith("## "):
            title, header = line[3:], None
            out[title] = []
        elif line.startswith("| ") and title is not None:
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            if header is None:
                header = cells
            else:
                out[title].append(dict(zip(header, cells, strict=True)))
    return out


def _num(cell: str) -> float:
    return float(cell)


def test_leaderboard_page_matches_the_store(tmp_path, capsys):
    from fjrun.store import Store

    page = tmp_path / "docs" / "leaderboard.md"
    store = tmp_path / "store"
    code, out, err = cli(["leaderboard", "--benchmark", "paper", "--controller", "pd",
                          "--controller", "dsc", "--trials", 2, "--stress-budget", 2,
                          "--set", "sim.t_end=0.2", "--out", page, "--store", store],
                         capsys)
    assert code == 0, err
    text = page.read_text()
    assert "--trials=2" in text and "--stress-budget=2" in text and "seed 0" in text
    tables = _tables(text)
    assert set(tables) == {"paper (robust), ideal loop", "paper (robust), sampled loop"}
    st = Store(store)
    for title, rows in tables.items():
        assert sorted(r["controller"] for r in rows) == ["dsc", "pd"], title
        for r in rows:
            rid = r["run"].strip("`")
            meta = st.read_meta(rid)
            m = meta["metrics"]
            for col, key in (("ITAE", "itae"), ("control effort", "control_effort"),
                             ("peak torque", "peak_torque")):
                assert r[col] == f"{m[key]:.4g}", (title, r["controller"], col)
            spec = meta["spec"]
            assert spec["controller"]["kind"] == r["controller"]
            assert spec["sim"]["t_end"] == 0.2
            sampled = "sampled" in title
            assert ((spec.get("implementation") or {}).get("rate_hz") == 1000) is sampled
            if sampled:
                assert spec["implementation"]["link_counts"] == 4096
                assert spec["implementation"]["motor_counts"] == 4096
                assert spec["plant"]["tau_max"] == 200.0
                assert _num(r["peak torque"]) <= 200.0 * (1 + 1e-9)
            for g in r["tuned gains"].split(", "):
                name, value = g.split("=")
                assert float(value) == pytest.approx(spec["controller"][name], rel=1e-3)
            worst = st.read_meta(r["worst run"].strip("`"))["metrics"]["itae"]
            assert r["worst ITAE (stress)"] == f"{worst:.4g}"
            assert math.isfinite(worst)
    figs = sorted(p.name for p in (tmp_path / "docs" / "figures" / "leaderboard").iterdir())
    assert figs == ["paper-ideal.png", "paper-sampled.png"]
    assert "figures/leaderboard/paper-ideal.png" in text
    assert "two-link, panda" in text  # the benchmarks not run are named


@pytest.mark.parametrize("args", [["--controller", "nope"], ["--controller", "open-loop"],
                                  ["--benchmark", "mars"], ["--trials", "0"]])
def test_leaderboard_bad_input_one_line(tmp_path, capsys, args):
    code, out, err = cli(["leaderboard", *args, "--out", tmp_path / "lb.md",
                          "--store", tmp_path / "st"], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and err.startswith("error:")
    assert not (tmp_path / "lb.md").exists() and not (tmp_path / "st").exists()
