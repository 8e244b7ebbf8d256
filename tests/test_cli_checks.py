"""Checks every command makes before its work: the output folder, the memory a run needs, the
options' values; and what each command's run.json records."""

import json

import pytest

from jaxtissue import ParameterError, cli, cost
from jaxtissue.cli import main

# Small runs of every command that computes (run and draw have tests of their own).
SMALL = {
    "dde": ["dde", "--t1", "12", "--dt", "0.05"],
    "hopf": ["hopf", "--prefactor", "paper", "--tau-b", "5", "80"],
    "stability": ["stability", "--rows", "2", "--cols", "3", "--points", "2"],
    "spectrum": ["spectrum", "--seeds", "2", "--groups", "1", "--t1", "60", "--t-drop", "10",
                 "--segment", "32"],
    "tissue": ["tissue", "--t1", "0.5", "--rows", "2", "--cols", "3", "--frames", "2"],
}


def _one_line_error(capsys, command):
    # Progress lines of a run that started ("tissue: 4 chunks") may come before the error.
    lines = [line for line in capsys.readouterr().err.strip().splitlines()
             if not line.startswith(f"{command}: ")]
    assert len(lines) == 1 and lines[0].startswith(f"jaxtissue {command}: error:"), lines
    return lines[0]


@pytest.mark.parametrize("command", sorted(SMALL))
def test_out_that_is_a_file_or_unwritable_fails_first(tmp_path, capsys, command):
    afile = tmp_path / "afile"
    afile.write_text("")
    assert main(SMALL[command] + ["--out", str(afile)]) == 2
    assert f"--out {afile} is a file, not a folder" in _one_line_error(capsys, command)
    # A folder below a file cannot be created.
    assert main(SMALL[command] + ["--out", str(afile / "sub")]) == 2
    assert "is not writable" in _one_line_error(capsys, command)


@pytest.mark.parametrize("command", ["dde", "hopf", "stability", "spectrum", "tissue"])
def test_runs_bigger_than_the_memory_are_refused_up_front(tmp_path, capsys, monkeypatch,
                                                           command):
    monkeypatch.setattr(cost, "available_memory", lambda: 1000)
    assert main(SMALL[command] + ["--out", str(tmp_path)]) == 2
    err = _one_line_error(capsys, command)
    assert "would need about" in err and "1 kB available" in err
    assert list(tmp_path.iterdir()) == []


def test_memory_check_passes_where_the_system_does_not_say(monkeypatch):
    def no_meminfo(*args, **kwargs):
        raise OSError("no /proc")

    monkeypatch.setattr("builtins.open", no_meminfo)
    assert cost.available_memory() is None
    cost.check_memory("anything", 1e30)


def test_available_memory_reads_meminfo():
    free = cost.available_memory()
    assert free is None or free > 0


@pytest.mark.parametrize("argv,message", [
    (["hopf", "--tau-a", "0", "10"], "--tau-a must be MIN MAX with 0 < MIN < MAX, got 0 10"),
    (["hopf", "--tau-b", "50", "5"], "--tau-b must be MIN MAX with 0 < MIN < MAX, got 50 5"),
    (["stability", "--set", "B_T=0"], "give its range with --b-t MIN MAX, not --set B_T=0"),
    (["stability", "--rows", "0"], "--rows must be a positive integer, got 0"),
    (["spectrum", "--segment", "1e9"], "--segment must be shorter than the recorded span "
     "--t1 - --t-drop = 700, got 1000000000.0"),
    (["tissue", "--t1", "1", "--frames", "0"], "--frames must be a positive integer, got 0"),
    (["dde", "--cells", "lattice", "--cols", "2"], "--cols must be an integer >= 3, got 2"),
])
def test_bad_options_are_named_with_plain_numbers(tmp_path, capsys, argv, message):
    assert main(argv + ["--out", str(tmp_path)]) == 2
    err = _one_line_error(capsys, argv[0])
    assert message in err and "Array(" not in err


def test_tissue_blow_up_names_the_time(tmp_path, capsys):
    # A 2 x 3 pinned stripe has no free vertex; 4 x 5 has. A perimeter a million times too
    # stiff for the step (dt kappa = 5e4): the random force's first nudge is amplified into
    # a jump of many edges. The step guard keeps every cell valid; without it the next step
    # breaks a cell, which the check after the chunk names (step and time) before anything
    # is drawn. (A random force that large is itself refused, see test_cli_run.)
    argv = ["tissue", "--t1", "1", "--rows", "4", "--cols", "5", "--frames", "4", "--set",
            "kappa=1e6"]
    assert main(argv + ["--out", str(tmp_path / "guarded")]) == 0
    capsys.readouterr()
    assert main(argv + ["--set", "step_guard=false", "--out", str(tmp_path)]) == 2
    err = _one_line_error(capsys, "tissue")
    assert "the tissue broke in step 1 (t = 0.1): cell" in err
    assert not (tmp_path / "tissue.png").exists()


@pytest.mark.parametrize("command", sorted(SMALL))
def test_every_command_records_options_and_provenance(tmp_path, command):
    assert main(SMALL[command] + ["--out", str(tmp_path)]) == 0
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["command"] == command and run["x64"] is False and run["out"] == str(tmp_path)
    assert set(run["provenance"]) == {"jaxtissue", "git_commit", "jax", "device", "precision",
                                      "devices", "processes", "threads"}
    assert run["provenance"]["precision"] == "float32"
    assert run["provenance"]["processes"] == 1 and run["provenance"]["devices"] >= 1


def test_parse_assignments():
    assert cli.parse_assignments(["A=20", "prefactor=paper", "division=true", "eps=1e-1"]) == {
        "A": 20, "prefactor": "paper", "division": True, "eps": 0.1}
    with pytest.raises(ParameterError, match="NAME=VALUE"):
        cli.parse_assignments(["A20"])
