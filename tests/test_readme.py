"""Every code block of README.md and of the documentation's pages (docs/*.md) runs as written.

``python`` blocks are executed, each in a fresh namespace, in a temporary folder (blocks that
write files leave them there). ``bash`` blocks that call ``jaxtissue`` run each command through
:func:`jaxtissue.cli.main` with small sizes substituted (SMALLER), so that the test checks the
commands and options the pages show rather than the full-size results; a bash line that runs
one of the documentation's scripts (``python docs/NAME.py``) runs it in a fresh interpreter
with its output sent to the temporary folder. Blocks that install packages or run the test
suite (SKIPPED) are not run; the long ones (SLOW) run with --runslow.
"""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from jaxtissue import cli

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# Blocks not run, by a text they contain: the set-up of a fresh machine and the test suite.
SKIPPED = ("pip install", "pytest")
# Blocks that take a minute or more on two cores: full-size tissue runs, the Hopf continuation
# and tissue stability, the SSA's compilations, the tissue commands, the coupled run of the
# README, the gallery.
SLOW = ("tt.run_tissue(mesh, p,", "jt.lone_cell_hopf_curve(", "jt.ssa.Network(",
        "jaxtissue tissue", "cp.run_coupled(stripe(6, 10)", "docs/gallery.py")

# Option values replaced in the pages' commands: (pattern, replacement) per command.
SMALLER = {
    "dde": [(r"--t1 \S+", "--t1 12"), (r"--cells lattice", "--cells lattice --rows 3 --cols 4")],
    "hopf": [],
    "tissue": [(r"--t1 \S+", "--t1 1"), (r"--rows \S+ --cols \S+", ""),
               (r"^", "--rows 4 --cols 5 --frames 2 ")],
    "spectrum": [(r"--seeds \S+", "--seeds 2 --groups 1"), (r"--t1 \S+", "--t1 60 --t-drop 10 "
                                                               "--segment 32")],
    "stability": [(r"--rows \S+ --cols \S+", "--rows 2 --cols 3")],
}


def _blocks(page):
    text = page.read_text()
    for m in re.finditer(r"^```(\w+)\n(.*?)^```", text, re.S | re.M):
        line = text.count("\n", 0, m.start()) + 1
        yield m.group(1), m.group(2), line


def _all_blocks():
    for page in PAGES:
        for kind, body, line in _blocks(page):
            yield page, kind, body, line


def _params(lang):
    out = []
    for page, kind, body, line in _all_blocks():
        if kind != lang:
            continue
        marks = []
        if any(s in body for s in SKIPPED):
            marks.append(pytest.mark.skip(reason="installs packages or runs the tests"))
        elif any(s in body for s in SLOW):
            marks.append(pytest.mark.slow)
        out.append(pytest.param(page, body, id=f"{page.relative_to(ROOT)}:{line}", marks=marks))
    return out


def _lines(body):
    """The command lines of a bash block as words (continuations joined, comments dropped)."""
    for line in body.replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        if words:
            yield words


def _commands(body):
    """The jaxtissue command lines of a bash block, without the program's name."""
    for words in _lines(body):
        if Path(words[0]).name == "jaxtissue":
            yield words[1:]


def _scripts(body):
    """The lines of a bash block that run a script of docs/ with Python: (script, arguments)."""
    for words in _lines(body):
        if Path(words[0]).name.startswith("python") and len(words) > 1 \
                and re.fullmatch(r"docs/\w+\.py", words[1]):
            yield ROOT / words[1], words[2:]


def test_pages_have_blocks_of_both_kinds():
    kinds = [kind for _, kind, _, _ in _all_blocks()]
    assert kinds.count("python") >= 6 and kinds.count("bash") >= 4
    assert any(kind == "python" for kind, _, _ in _blocks(ROOT / "README.md"))


def test_every_block_is_run():
    # Only python and bash blocks run; the others must be data, not code to try.
    for page, kind, _, line in _all_blocks():
        assert kind in ("python", "bash", "bibtex", "text"), f"{page.name}:{line}: ```{kind}"


@pytest.mark.parametrize("page, body", _params("python"))
def test_python_block_runs(page, body, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(body, str(page), "exec"), {"__name__": "docs"})


@pytest.mark.parametrize("page, body", _params("bash"))
def test_bash_block_runs(page, body, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    commands, scripts = list(_commands(body)), list(_scripts(body))
    assert commands or scripts, "a bash block without a jaxtissue command or a docs/ script"
    for argv in commands:
        command, rest = argv[0], " ".join(shlex.quote(a) for a in argv[1:])
        for pattern, repl in SMALLER[command]:
            rest = re.sub(pattern, repl, rest, flags=re.M)
        assert cli.main([command, *shlex.split(rest)]) == 0, (command, rest)
    for script, args in scripts:
        done = subprocess.run([sys.executable, str(script), *args, "--out", str(tmp_path / "out")],
                              cwd=ROOT, capture_output=True, text=True, timeout=1800)
        assert done.returncode == 0, done.stderr[-3000:]


def test_generated_parts_of_the_pages_are_built():
    # The markers of docs/hooks.py: every command's help, every stored benchmark table, the
    # gallery's pictures (small files, each on the page).
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    for page in PAGES:
        text = hooks.expand(page.read_text())
        assert "<!-- cli -->" not in text and "<!-- benchmark" not in text, page.name
    cli_page = hooks.expand((ROOT / "docs" / "cli.md").read_text())
    for name in ("dde", "draw", "hopf", "run", "spectrum", "stability", "sweep", "tissue"):
        assert f"### jaxtissue {name}\n" in cli_page and f"usage: jaxtissue {name}" in cli_page
    gallery = json.loads((ROOT / "docs" / "gallery" / "gallery.json").read_text())["pictures"]
    page = hooks.gallery()
    for picture in gallery:
        path = ROOT / "docs" / "gallery" / picture["file"]
        assert path.stat().st_size < 300_000, path.name
        assert f"(gallery/{picture['file']})" in page


@pytest.mark.slow
def test_growing_patch_example_divides(tmp_path, monkeypatch):
    # The growing patch at its full size (~1-2 minutes): the run must show divisions.
    from jaxtissue.io import read_csv

    monkeypatch.chdir(tmp_path)
    body = next(b for _, kind, b, _ in _all_blocks() if kind == "bash" and "a growing patch" in b)
    argv = next(a for a in _commands(body) if "growth_rate=0.3" in " ".join(a))
    assert cli.main(argv) == 0
    table = read_csv(tmp_path / "results" / "topology.csv")
    assert table["divisions"][-1] > 0 and table["cells"][-1] > table["cells"][0]
