"""The docs cannot rot: their examples run, the files and commands they name exist.

- Every ```python block of README.md and docs/*.md runs, the blocks of one file in order in one
  namespace, in a temporary folder. A block may be left out only with a visible reason: the line
  right before it is ``<!-- doc-test: skip (why) -->``.
- Every scene (```json block with a "task") in docs/*.md is read and planned, and the plan is
  certified; every row of the error table in docs/scenes.md gives the error it names.
- Every repository path a doc names (``benchmarks/x.py``, ``docs/y.md``, ``editmp/...``) exists;
  every ``editmp <command>`` is a real subcommand, and the command lines in code blocks parse with
  the CLI's own parser; every ``python benchmarks/x.py --flag`` names a flag that script declares.
- No file of the repository outside tests/ and benchmarks/ names the data folder beside it.
- The API reference (mkdocs + mkdocstrings, the ``docs`` extra) builds with ``--strict``.
"""

from __future__ import annotations

import ast
import copy
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
RUN_DOCS = [p for p in DOCS if p.name != "CHANGELOG.md"]  # the changelog's examples are history
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```[ \t]*$", re.S | re.M)
SKIP = re.compile(r"<!--\s*doc-test:\s*skip\s*\((.+?)\)\s*-->\s*$")


def rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


def blocks(path: Path):
    """(language, code, skip reason or None, line) of every fenced block."""
    text = path.read_text()
    out = []
    for m in FENCE.finditer(text):
        before = text[: m.start()].rstrip("\n").rsplit("\n", 1)[-1]
        skip = SKIP.search(before)
        line = text.count("\n", 0, m.start()) + 1
        out.append((m.group(1), m.group(2), skip.group(1).strip() if skip else None, line))
    return out


def prose(path: Path) -> str:
    """The text outside fenced blocks."""
    return FENCE.sub("", path.read_text())


# ----------------------------------------------------------------------------- examples run
def python_blocks(path):
    return [b for b in blocks(path) if b[0] == "python"]


@pytest.mark.parametrize("path", [p for p in RUN_DOCS if python_blocks(p)], ids=rel)
def test_python_examples_run(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace = {"__name__": "doc_example"}
    ran = 0
    for _, code, skip, line in python_blocks(path):
        if skip is not None:
            assert skip, f"{rel(path)}:{line}: a skipped block must say why"
            continue
        exec(compile("\n" * (line) + code, str(path), "exec"), namespace)
        ran += 1
    assert ran, f"{rel(path)}: every python block is skipped"


def test_every_skip_has_a_reason_and_precedes_a_block():
    for path in DOCS:
        text = path.read_text()
        for m in re.finditer(r"<!--\s*doc-test:.*?-->", text):
            assert SKIP.search(m.group(0)), f"{rel(path)}: malformed marker {m.group(0)!r}"
            rest = text[m.end():].lstrip(" \t")
            assert rest.startswith("\n```"), f"{rel(path)}: {m.group(0)!r} is not right before a code block"


def doc_scenes():
    out = []
    for path in sorted((ROOT / "docs").glob("*.md")):
        for lang, code, _, line in blocks(path):
            if lang == "json":
                d = json.loads(code)  # every JSON block of the docs is valid JSON
                if isinstance(d, dict) and "task" in d:
                    out.append(pytest.param(path, code, id=f"{rel(path)}:{line}:{d['task']}"))
    return out


@pytest.mark.parametrize("path,text", doc_scenes())
def test_doc_scenes_plan_and_certify(path, text):
    import editmp

    scene = editmp.Scene.from_json(text)
    editmp.get_task(scene.task, scene.tool).ve(scene)  # a task that takes any tool: bound to the scene's
    if scene.task not in editmp.TASKS:  # no shipped model (reach): the scene is valid, planning needs a trained one
        return
    p = editmp.plan(scene)
    assert p.certificate.ok and p.goal_error <= 5e-4


def test_each_task_has_a_complete_example_in_scenes_md():
    tasks = [json.loads(code)["task"] for lang, code, _, _ in blocks(ROOT / "docs" / "scenes.md") if lang == "json"]
    assert sorted(set(tasks)) == ["avoid", "chair", "rectangle"]


def error_rows():
    text = (ROOT / "docs" / "scenes.md").read_text()
    rows = re.findall(r"^\| (rectangle|avoid|chair) \| `(.+?)` \| `(.+?)` \|$", text, re.M)
    assert len(rows) >= 30
    return rows


def test_scene_error_table_is_what_the_code_says():
    import editmp

    examples = {}
    for lang, code, _, _ in blocks(ROOT / "docs" / "scenes.md"):
        if lang == "json":
            examples.setdefault(json.loads(code)["task"], json.loads(code))
    for task, change, expected in error_rows():
        ns = {"d": copy.deepcopy(examples[task])}
        exec(change, ns)
        d = ns["d"]
        try:
            scene = editmp.Scene.from_json(d) if isinstance(d, str) else editmp.Scene.from_dict(d)
            editmp.get_task(scene.task, scene.tool).ve(scene)  # a task that takes any tool: bound to the scene's
        except editmp.EditMPError as e:
            got = f"{type(e).__name__}: {e}"
        else:
            got = "no error"
        assert got == expected, f"{task}: {change}"


# ----------------------------------------------------------------------------- names exist
PATH = re.compile(r"(?<![\w./<>-])((?:benchmarks|docs|editmp|safety|postproc|tests|\.ci)/[\w.<>*/-]*[\w*>])")
TOP = re.compile(r"(?<![\w./-])(README\.md|CHANGELOG\.md|pyproject\.toml|constraints\.txt|mkdocs\.yml)\b")


def named_paths(path: Path):
    text = path.read_text()
    return sorted(set(PATH.findall(text)) | set(TOP.findall(text)))


@pytest.mark.parametrize("path", DOCS, ids=rel)
def test_named_files_exist(path):
    missing = []
    for name in named_paths(path):
        pattern = re.sub(r"<[^>]*>", "*", name)
        found = list(ROOT.glob(pattern)) if "*" in pattern else [ROOT / pattern] if (ROOT / pattern).exists() else []
        if not found:
            missing.append(name)
    assert not missing, f"{rel(path)} names files that do not exist: {missing}"


def _parser():
    from editmp.cli import build_parser

    return build_parser()


def subcommands() -> set[str]:
    import argparse

    sub = next(a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def command_lines(path: Path):
    """Shell lines of the code blocks (not python or json), split at && ; |."""
    out = []
    for lang, code, _, line in blocks(path):
        if lang in ("python", "json", "yaml", "toml"):
            continue
        for k, ln in enumerate(code.splitlines()):
            try:
                tokens = shlex.split(ln, comments=True)
            except ValueError:
                continue
            part = []
            for t in tokens + ["&&"]:
                if t in ("&&", ";", "|", "||"):
                    if part:
                        out.append((part, line + 1 + k))
                    part = []
                else:
                    part.append(t)
    return out


def editmp_argv(tokens):
    """The CLI arguments of a command line that runs editmp (``editmp ...``, ``-m editmp ...``), else None."""
    if tokens and tokens[0] == "editmp":
        return tokens[1:]
    for i in range(len(tokens) - 1):
        if tokens[i] == "-m" and tokens[i + 1] == "editmp":
            return tokens[i + 2:]
    return None


@pytest.mark.parametrize("path", DOCS, ids=rel)
def test_named_commands_exist_and_parse(path, capsys):
    names = subcommands()
    # inline mentions: `editmp plan ...`, `python -m editmp train ...`
    for m in re.finditer(r"`(?:python3? -m )?editmp ([a-z][\w-]*)", prose(path)):
        assert m.group(1) in names, f"{rel(path)}: `editmp {m.group(1)}` is no subcommand of {sorted(names)}"
    # full command lines in code blocks parse with the CLI's own parser
    for tokens, line in command_lines(path):
        argv = editmp_argv(tokens)
        if argv is None:
            continue
        sub = list(argv)
        while sub[:1] == ["--task-module"]:  # the one option before the command
            sub = sub[2:]
        assert sub and sub[0] in names, f"{rel(path)}:{line}: {' '.join(tokens)}"
        # the repository's own task modules are imported (a user's, such as my_task.py, are not here)
        modules = [argv[i + 1] for i in range(len(argv) - 1) if argv[i] == "--task-module" and (ROOT / argv[i + 1]).is_file()]
        try:
            if modules:  # the command's own tasks first, as the command line does, then its parser
                import os

                from editmp.cli import _import_task_modules, build_parser

                here = os.getcwd()
                os.chdir(ROOT)
                try:
                    _import_task_modules(modules)
                    build_parser().parse_args(argv)
                finally:
                    os.chdir(here)
            else:
                _parser().parse_args(argv)
        except SystemExit:
            pytest.fail(f"{rel(path)}:{line}: does not parse: {' '.join(tokens)}\n{capsys.readouterr().err}")


def declared_flags(script: Path) -> set[str]:
    """Option strings of every ``add_argument`` call in a script (read, not run)."""
    flags = {"-h", "--help"}
    for node in ast.walk(ast.parse(script.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_argument":
            flags |= {a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)}
    return flags


def benchmark_command_lines(path: Path):
    out = [(t, line) for t, line in command_lines(path)]
    for m in re.finditer(r"`(python3? benchmarks/[^`]+)`", prose(path)):
        out.append((shlex.split(m.group(1)), 0))
    return [(t, line) for t, line in out
            if len(t) >= 2 and t[0].startswith("python") and t[1].startswith("benchmarks/")]


@pytest.mark.parametrize("path", DOCS, ids=rel)
def test_benchmark_command_lines_name_real_flags(path):
    for tokens, line in benchmark_command_lines(path):
        if "<" in tokens[1]:  # a placeholder: `python benchmarks/<script>.py`
            assert list(ROOT.glob(re.sub(r"<[^>]*>", "*", tokens[1]))), f"{rel(path)}:{line}: {tokens[1]}"
            continue
        script = ROOT / tokens[1]
        assert script.is_file(), f"{rel(path)}:{line}: {tokens[1]} does not exist"
        flags = declared_flags(script)
        for t in (t.strip("[]") for t in tokens[2:]):  # "[--n 200]": an optional flag in a usage line
            if t.startswith("-") and not re.fullmatch(r"-\d.*", t):
                assert t.split("=", 1)[0] in flags, f"{rel(path)}:{line}: {tokens[1]} has no option {t}"


def test_the_checks_catch_what_they_look_for(tmp_path):
    """The path and command checks are not vacuous: each finds a made-up name."""
    doc = tmp_path / "x.md"
    doc.write_text("See `benchmarks/no_such.py` and `editmp frobnicate`.\n\n"
                   "```\neditmp plan avoid --no-such-flag\n```\n")
    assert "benchmarks/no_such.py" in named_paths(doc)
    assert not (ROOT / "benchmarks/no_such.py").exists()
    assert re.search(r"`editmp ([a-z][\w-]*)", prose(doc)).group(1) not in subcommands()
    (tokens, _), = command_lines(doc)
    with pytest.raises(SystemExit):
        _parser().parse_args(editmp_argv(tokens))
    doc.write_text("<!-- doc-test: skip (needs a controller) -->\n```python\nraise SystemExit\n```\n\n"
                   "```python\nx = 1\n```\n")
    assert [b[2] for b in python_blocks(doc)] == ["needs a controller", None]
    assert "--n" in declared_flags(ROOT / "benchmarks" / "bench_plan.py")
    assert "--no-such-flag" not in declared_flags(ROOT / "benchmarks" / "bench_plan.py")


# ----------------------------------------------------------------------------- no path outside
def repository_files():
    """The files of the checkout: git's tracked and untracked-not-ignored ones, else a walk without
    the environment and build folders."""
    try:
        r = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                           capture_output=True, check=True)
        files = [ROOT / f for f in r.stdout.decode().split("\0") if f]
    except (OSError, subprocess.CalledProcessError):
        skip = {".git", ".venv", "site", "__pycache__", "out"}
        files = []
        for d, dirs, names in os.walk(ROOT):
            dirs[:] = [x for x in dirs if x not in skip]
            files += [Path(d) / n for n in names]
    return [f for f in files if f.is_file()]


def test_no_file_outside_tests_and_benchmarks_names_the_data_folder():
    needle = "../" + "shared"
    offenders = []
    for f in repository_files():
        r = f.relative_to(ROOT).parts
        if r[0] in ("tests", "benchmarks"):
            continue
        try:
            text = f.read_text()
        except (UnicodeDecodeError, OSError):
            continue
        if needle in text:
            offenders.append(str(f.relative_to(ROOT)))
    assert not offenders, offenders


# ----------------------------------------------------------------------------- API reference
def test_api_reference_builds_without_warnings(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    pytest.importorskip("mkdocstrings_handlers.python")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-4000:]
    assert "WARNING" not in log, log[-4000:]
    for page in ("api/safety", "api/postproc", "api/editmp", "scenes", "training"):
        assert (tmp_path / "site" / page / "index.html").is_file(), page
