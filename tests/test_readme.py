"""Every code block of README.md runs as written.

``python`` blocks are executed, each in a fresh namespace, in a temporary folder (blocks that
write files leave them there). ``bash`` blocks that call ``jaxtissue`` run each command through
:func:`jaxtissue.cli.main` with small sizes substituted (SMALLER), so that the test checks the
commands and options the README shows rather than the full-size results. Blocks that install
packages or run the test suite (SKIPPED) are not run; the long ones (SLOW) run with --runslow.
"""

import re
import shlex
from pathlib import Path

import pytest

from jaxtissue import cli

README = Path(__file__).resolve().parents[1] / "README.md"

# Blocks not run, by a text they contain: the set-up of a fresh machine and the test suite.
SKIPPED = ("pip install", "pytest")
# Blocks that take a minute or more on two cores: full-size tissue runs, the Hopf continuation
# and tissue stability, the SSA's compilations, the tissue commands.
SLOW = ("tt.run_tissue(mesh, p,",
        "jt.lone_cell_hopf_curve(", "jt.ssa.Network(", "jaxtissue tissue")

# Option values replaced in the README's commands: (pattern, replacement) per command.
SMALLER = {
    "dde": [(r"--t1 \S+", "--t1 12"), (r"--cells lattice", "--cells lattice --rows 3 --cols 4")],
    "hopf": [],
    "tissue": [(r"--t1 \S+", "--t1 1"), (r"--rows \S+ --cols \S+", ""),
               (r"^", "--rows 4 --cols 5 --frames 2 ")],
    "spectrum": [(r"--seeds \S+", "--seeds 2 --groups 1"), (r"--t1 \S+", "--t1 60 --t-drop 10 "
                                                               "--segment 32")],
    "stability": [(r"--rows \S+ --cols \S+", "--rows 2 --cols 3")],
}


def _blocks():
    text = README.read_text()
    for m in re.finditer(r"^```(\w+)\n(.*?)^```", text, re.S | re.M):
        line = text.count("\n", 0, m.start()) + 1
        yield m.group(1), m.group(2), line


def _params(lang):
    out = []
    for kind, body, line in _blocks():
        if kind != lang:
            continue
        marks = []
        if any(s in body for s in SKIPPED):
            marks.append(pytest.mark.skip(reason="installs packages or runs the tests"))
        elif any(s in body for s in SLOW):
            marks.append(pytest.mark.slow)
        out.append(pytest.param(body, id=f"line{line}", marks=marks))
    return out


def _commands(body):
    """The jaxtissue command lines of a bash block (continuations joined, comments dropped)."""
    for line in body.replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        if words and Path(words[0]).name == "jaxtissue":
            yield words[1:]


def test_readme_has_blocks_of_both_kinds():
    kinds = [kind for kind, _, _ in _blocks()]
    assert kinds.count("python") >= 6 and kinds.count("bash") >= 4


@pytest.mark.parametrize("body", _params("python"))
def test_python_block_runs(body, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(body, str(README), "exec"), {"__name__": "readme"})


@pytest.mark.parametrize("body", _params("bash"))
def test_bash_block_runs(body, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    commands = list(_commands(body))
    assert commands, "a bash block without a jaxtissue command"
    for argv in commands:
        command, rest = argv[0], " ".join(shlex.quote(a) for a in argv[1:])
        for pattern, repl in SMALLER[command]:
            rest = re.sub(pattern, repl, rest, flags=re.M)
        assert cli.main([command, *shlex.split(rest)]) == 0, (command, rest)


@pytest.mark.slow
def test_growing_patch_example_divides(tmp_path, monkeypatch):
    # The README's growing patch at its full size (~1-2 minutes): the run must show divisions.
    from jaxtissue.io import read_csv

    monkeypatch.chdir(tmp_path)
    body = next(b for kind, b, _ in _blocks() if kind == "bash" and "a growing patch" in b)
    argv = next(a for a in _commands(body) if "growth_rate=0.3" in " ".join(a))
    assert cli.main(argv) == 0
    table = read_csv(tmp_path / "results" / "topology.csv")
    assert table["divisions"][-1] > 0 and table["cells"][-1] > table["cells"][0]
