"""docs/extending.md's tutorial, run as written: its files are written from the page,
its commands run in order in a temporary folder, and their output is checked.

Two liberties, both for speed and to work offline: ``pip install -e .`` is done the
way tests/test_plugins.py makes a package visible (a ``*.dist-info`` folder with
METADATA and entry_points.txt, written from the tutorial's pyproject.toml, on
PYTHONPATH next to its ``src``), and every ``fjrun simulate`` / ``fjrun compare``
gets ``--set sim.t_end=0.3`` appended (a later --set wins). bench/new_user.py runs
the same commands with a real pip install in a fresh virtual environment.
"""

import os
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "extending.md"
FENCE = re.compile(r"^```(\w+)([^\n]*)\n(.*?)^```$", re.M | re.S)


def tutorial(text: str | None = None):
    """The tutorial section's files {path: text} and commands, in page order."""
    text = DOC.read_text() if text is None else text
    start = text.index("## Tutorial")
    end = text.index("\n## ", start + 1)
    files, commands = {}, []
    for m in FENCE.finditer(text[start:end]):
        lang, info, body = m.group(1), m.group(2), m.group(3)
        where = re.search(r"file=(\S+)", info)
        if where:
            files[where.group(1)] = body
        elif lang == "bash":
            commands += [ln for ln in body.splitlines() if ln.strip()
                         and not ln.lstrip().startswith("#")]
    return files, commands


def visible(package: Path, site: Path) -> None:
    """What pip install -e would make importlib.metadata see (its src goes on the path)."""
    meta = tomllib.loads((package / "pyproject.toml").read_text())["project"]
    dist = site / f"{meta['name'].replace('-', '_')}-{meta['version']}.dist-info"
    dist.mkdir(parents=True, exist_ok=True)
    (dist / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {meta['name']}\nVersion: {meta['version']}\n")
    lines = []
    for group, eps in meta["entry-points"].items():
        lines += [f"[{group}]", *(f"{k} = {v}" for k, v in eps.items())]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")


def test_the_tutorial_names_its_files_and_commands():
    files, commands = tutorial()
    assert set(files) == {"fjrun-ff-pd/pyproject.toml", "fjrun-ff-pd/try.toml",
                          "fjrun-ff-pd/src/fjrun_ff_pd/__init__.py"}
    assert commands[0].startswith("mkdir") and "pip install -e ." in " ".join(commands)
    assert [c for c in commands if "--benchmark" in c] == [
        "fjrun compare ff-pd dsc --benchmark paper --scenario nominal",
        "fjrun compare ff-pd dsc --benchmark two-link --scenario nominal"]
    # the controller module the page shows follows the contract (checked like a plug-in)
    meta = tomllib.loads(files["fjrun-ff-pd/pyproject.toml"])
    assert meta["project"]["entry-points"]["fjrun.controllers"] == {"ff-pd": "fjrun_ff_pd"}


def test_every_tutorial_command_runs(tmp_path):
    files, commands = tutorial()
    work = tmp_path / "work"
    work.mkdir()
    site = tmp_path / "site"
    site.mkdir()
    env = dict(os.environ)
    env.pop("FJRUN_NO_PLUGINS", None)
    env["FJRUN_STORE"] = str(tmp_path / "results")
    env["PYTHONPATH"] = os.pathsep.join([str(site), str(ROOT)])
    fjrun = [sys.executable, "-m", "fjrun"]
    cwd = work
    outputs = []
    for line in commands:
        words = shlex.split(line)
        extra_env = {}
        while words and re.match(r"^[A-Z_]+=", words[0]):
            k, _, v = words.pop(0).partition("=")
            extra_env[k] = v
        if words[0] == "mkdir":
            subprocess.run(words, cwd=cwd, check=True)
            for path, body in files.items():  # the page shows the files after the mkdir
                (work / path).parent.mkdir(parents=True, exist_ok=True)
                (work / path).write_text(body)
            continue
        if words[0] == "cd":
            cwd = cwd / words[1]
            continue
        if words[:4] == ["python", "-m", "pip", "install"]:
            assert words[4:] == ["-e", "."]
            visible(cwd, site)
            env["PYTHONPATH"] = os.pathsep.join([str(site), str(cwd / "src"), str(ROOT)])
            continue
        assert words[0] == "fjrun", line
        args = fjrun + words[1:]
        if words[1] in ("simulate", "compare"):
            args += ["--set", "sim.t_end=0.3"]
        r = subprocess.run(args, cwd=cwd, env={**env, **extra_env}, capture_output=True,
                           text=True, timeout=600)
        assert r.returncode == 0, f"{line}: exit {r.returncode}\n{r.stdout}\n{r.stderr}"
        assert "skipped" not in r.stderr, r.stderr  # the plug-in was taken
        outputs.append((line, r.stdout))
    by_line = dict(outputs)
    assert "try.toml: ok (try-ff-pd, ff-pd)" in by_line["fjrun validate try.toml"]
    for line, out in outputs:
        if line.startswith("fjrun simulate"):
            assert re.search(r"try-ff-pd\s+nominal\s+ff-pd\s+(ok|cached)\s", out), out
        if line.startswith("fjrun compare"):
            assert re.search(r"nominal\s+ff-pd\s+q_l, dq_l, q_r, dq_r\s+ok", out), out
            assert re.search(r"nominal\s+dsc\s+.*\sok\s", out), out
    two = by_line["fjrun compare ff-pd dsc --benchmark two-link --scenario nominal"]
    assert two.lstrip().startswith("two-link")


def test_the_example_plugin_is_as_long_as_the_page_says():
    said = re.search(r"one\s+(\d+)-line module", DOC.read_text())
    module = ROOT / "examples" / "plugin-controller" / "src" / "fjrun_my_pd" / "__init__.py"
    assert said and int(said.group(1)) == len(module.read_text().splitlines())
