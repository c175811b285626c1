"""The documentation as a reference: no doc, module or comment names a work session
or an issue number; every benchmark script says how to run it and what it prints,
and every reference to one names a script that exists; the API reference's objects
have docstrings; and the mkdocs site builds with ``--strict`` (a broken link, a page
missing from the nav or a docstring mkdocstrings cannot render fails)."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# "issue 12", "issue-16", "issue #7", "issues 10 and 11", "(issue: ...)", "(issue 12;",
# "this session", "a later session", "stop 3": history that belongs in CHANGELOG.md
DIARY = re.compile(
    r"\bissues?[ -]?#?\d+"
    r"|\(issue\b"
    r"|\bissue\d+"
    r"|(?<![\"'])\bsessions?\b"
    r"|\bstop \d+\b",
    re.IGNORECASE,
)
TEXT_SUFFIXES = {".md", ".py", ".toml", ".txt", ".rst", ".yml", ".yaml", ".cfg", ".ini"}


def _files() -> list[Path]:
    out = [ROOT / "README.md", ROOT / "mkdocs.yml"]
    for top in ("docs", "fjrun"):
        out += sorted(p for p in (ROOT / top).rglob("*")
                      if p.is_file() and p.suffix in TEXT_SUFFIXES and "__pycache__" not in p.parts)
    return [p for p in out if p.is_file()]


def test_no_session_or_issue_references():
    hits = []
    for path in _files():
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            m = DIARY.search(line)
            if m:
                hits.append(f"{path.relative_to(ROOT)}:{i}: {m.group(0)!r}: {line.strip()[:120]}")
    assert not hits, ("docs and code state the product as it is today; history goes to "
                      "CHANGELOG.md:\n" + "\n".join(hits))


def test_diary_pattern():
    for bad in ("since issue 17, every", "(issue 12)", "issue 11's arms", "Issue-16",
                "bench/" + "issue16.py", "this session", "a later session", "stop 3 of 5"):
        assert DIARY.search(bad), bad
    for good in ("scope=\"session\"", "start_new_session=True", "a stiff issue", "the issues",
                 "stops the run", "issue a warning"):
        assert not DIARY.search(good), good


BENCH = sorted((ROOT / "bench").glob("*.py"))


@pytest.mark.parametrize("path", BENCH, ids=[p.name for p in BENCH])
def test_bench_script_says_how_to_run_it(path):
    assert not re.search(r"issue|session|stop\d", path.stem, re.IGNORECASE), (
        f"{path.name}: name a benchmark script by what it measures")
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
    assert doc, f"bench/{path.name}: no module docstring"
    assert re.search(rf"python[0-9.]* +(-m +)?bench/{re.escape(path.name)}", doc), (
        f"bench/{path.name}: the docstring gives no command (`python bench/{path.name} ...`)")
    assert re.search(r"print|writes|stdout|table|exit", doc, re.IGNORECASE), (
        f"bench/{path.name}: the docstring does not say what it prints")


def test_references_to_bench_scripts_exist():
    names = {p.name for p in BENCH}
    ref = re.compile(r"bench/([A-Za-z0-9_]+\.py)")
    where = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *BENCH,
             *sorted((ROOT / "tests").rglob("*.py")), *sorted((ROOT / "fjrun").rglob("*.py"))]
    missing = []
    for path in where:
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for m in ref.finditer(line):
                if m.group(1) not in names:
                    missing.append(f"{path.relative_to(ROOT)}:{i}: bench/{m.group(1)}")
    assert not missing, "references to benchmark scripts that do not exist:\n" + "\n".join(missing)


def _api_objects() -> list[str]:
    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    return re.findall(r"^::: *([\w.]+)", text, re.MULTILINE)


def _resolve(dotted: str):
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:]:
            obj = getattr(obj, name)
        return obj
    raise ImportError(dotted)


def test_api_reference_objects_have_docstrings():
    objects = _api_objects()
    for required in ("fjrun.spec.load_spec", "fjrun.simulation.simulate", "fjrun.store.Store",
                     "fjrun.result.SimResult", "fjrun.blocks.plugins.ControllerBlock"):
        assert required in objects, f"docs/api.md does not document {required}"
    from fjrun.blocks import plugins

    for proto in plugins.CONTRACTS.values():
        name = f"fjrun.blocks.plugins.{proto.__name__}"
        assert name in objects, f"docs/api.md does not document {name}"
    missing = []
    for dotted in objects:
        obj = _resolve(dotted)
        if not inspect.getdoc(obj):
            missing.append(dotted)
        if inspect.isclass(obj):
            for name, member in vars(obj).items():
                if name.startswith("_") or not (inspect.isfunction(member) or isinstance(member, property)):
                    continue
                if not (member.__doc__ or "").strip():
                    missing.append(f"{dotted}.{name}")
    assert not missing, "the API reference renders these without a docstring:\n" + "\n".join(missing)


def _have_mkdocs() -> str | None:
    for mod in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python"):
        try:
            if importlib.util.find_spec(mod) is None:
                return mod
        except ModuleNotFoundError:
            return mod
    return None


def test_mkdocs_build_strict(tmp_path):
    absent = _have_mkdocs()
    if absent:
        pytest.skip(f"{absent} is not installed (pip install -e '.[docs]'): the site is not built")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet",
                           "-f", str(ROOT / "mkdocs.yml"), "-d", str(tmp_path / "site")],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    assert (tmp_path / "site" / "api" / "index.html").is_file()
    api = (tmp_path / "site" / "api" / "index.html").read_text(encoding="utf-8")
    for name in ("load_spec", "simulate", "SimResult", "Store", "ControllerBlock"):
        assert name in api, f"the API page does not render {name}"
    raw = re.findall(r":(?:class|func|meth|mod|data|attr|exc):`[^`]*`", api)
    assert not raw, f"Sphinx roles shown as raw text on the API page: {raw[:5]}"


def test_sphinx_roles_render_as_code():
    sys.path.insert(0, str(ROOT / "docs" / "hooks"))
    try:
        from sphinx_roles import unrole
    except ImportError as exc:  # griffe absent: the docs extra is not installed
        pytest.skip(f"{exc}")
    finally:
        sys.path.pop(0)
    assert unrole("see :class:`fjrun.result.Columns` and :func:`~fjrun.simulate`, "
                  ":meth:`.check`") == "see `fjrun.result.Columns` and `fjrun.simulate`, `check`"


def test_every_page_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    pages = sorted(p.name for p in (ROOT / "docs").glob("*.md"))
    missing = [p for p in pages if not re.search(rf":\s*{re.escape(p)}\s*$", nav, re.MULTILINE)]
    assert not missing, f"docs pages not in mkdocs.yml's nav: {missing}"
