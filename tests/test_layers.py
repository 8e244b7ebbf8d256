"""The layers point one way: the command line (jaxtissue.cli, jaxtissue.commands) uses the
library, never the reverse. The library names its arguments, not the command's flags, and
importing the package loads no workflow and no command."""

import argparse
import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from jaxtissue import ParameterError, cli
from jaxtissue.spectrum import check_spectrum_options

PACKAGE = Path(cli.__file__).parent
ROOT = PACKAGE.parent


def _flags() -> set[str]:
    """Every long option of the command and its sub-commands, from the parsers themselves."""
    parser = cli.build_parser()
    parsers = [parser] + [p for a in parser._actions if isinstance(a, argparse._SubParsersAction)
                          for p in a.choices.values()]
    return {s for p in parsers for a in p._actions for s in a.option_strings
            if s.startswith("--")}


def _library_files() -> list[Path]:
    return sorted(f for f in PACKAGE.rglob("*.py")
                  if f != PACKAGE / "cli.py" and PACKAGE / "commands" not in f.parents)


def _literals(tree: ast.AST):
    """The string literals of a module (the parts of f-strings too), less docstrings, which
    may tell how the command is called."""
    docs = {id(node.body[0].value) for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef,
                                 ast.AsyncFunctionDef))
            and node.body and isinstance(node.body[0], ast.Expr)
            and isinstance(node.body[0].value, ast.Constant)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and id(node) not in docs:
            yield node


def test_the_library_never_names_a_flag_of_the_command():
    flags = _flags()
    assert {"--t1", "--t-drop", "--max-hours", "--processes", "--x64"} <= flags
    found = []
    for path in _library_files():
        for node in _literals(ast.parse(path.read_text(), str(path))):
            for word in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", node.value):
                if word in flags:
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {word}")
    assert not found, "\n".join(found)


def test_importing_the_package_loads_no_workflow_and_no_command():
    code = ("import sys, jaxtissue; print(sorted(m for m in sys.modules if m.split('.')[:2] in "
            "(['jaxtissue', 'workflows'], ['jaxtissue', 'cli'], ['jaxtissue', 'commands'])))")
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip() == "[]"


def test_a_message_names_arguments_in_python_and_flags_on_the_command_line():
    with pytest.raises(ParameterError) as info:
        check_spectrum_options(seeds=6, t1=800.0, t_drop=100.0, dt=0.25, segment=256.0,
                               groups=4)
    assert str(info.value) == "groups must be a positive divisor of seeds=6, got 4"
    flags = {"groups": "--groups", "seeds": "--seeds"}
    assert info.value.spelled(flags.get) == ("--groups must be a positive divisor of --seeds 6, "
                                             "got 4")
