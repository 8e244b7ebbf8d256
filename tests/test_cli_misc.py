"""What a run says about itself: ``jaxtissue --version``, printed parameter sets, and the
provenance record of io.provenance."""

import dataclasses
import json
import os
import shutil
import subprocess
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtissue
from jaxtissue import KineticParams, TissueParams, io, preset
from jaxtissue.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _pyproject_version() -> str:
    with (ROOT / "pyproject.toml").open("rb") as fh:
        return tomllib.load(fh)["project"]["version"]


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    # Checked against the packaging metadata, a source independent of jaxtissue.__version__.
    assert capsys.readouterr().out == f"jaxtissue {_pyproject_version()}\n"
    assert jaxtissue.__version__ == _pyproject_version()


PARAMETER_SETS = [preset("fig3"), preset("fig4"), preset("fig2b", prefactor="paper"),
                  TissueParams(), TissueParams(division=True, boundary="free", kappa=0.05)]


@pytest.mark.parametrize("params", PARAMETER_SETS, ids=lambda p: type(p).__name__)
def test_printed_parameters_show_every_field(params):
    text = str(params)
    assert text == repr(params)
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        # A numeric field is a numpy scalar: shown as the Python number it holds.
        value = value.item() if isinstance(value, np.generic) else value
        assert f"{f.name}={value!r}" in text, (f.name, text)
    # The text is Python that rebuilds an equal parameter set.
    again = eval(text, {"KineticParams": KineticParams, "TissueParams": TissueParams})
    assert again == params


def test_fig3_preset_prints_its_values(capsys):
    print(preset("fig3"))
    out = capsys.readouterr().out
    for piece in ("A=500.0", "B=5.0", "tau=6.0", "kpd=200.0", "kmd=1000.0", "A_T=500.0",
                  "N=1", "alpha=0.05", "prefactor='derived'", "propensity='mass_action'"):
        assert piece in out
    assert max(len(line) for line in out.splitlines()) <= 88


def test_printing_works_on_batched_and_traced_parameters():
    batch = jax.vmap(lambda a: preset("fig3").replace(A=a))(jnp.arange(3.0))
    assert "A=f32[3]" in repr(batch)

    @jax.jit
    def traced(p):
        assert "A=" in repr(p) and "prefactor='derived'" in repr(p)
        return p.A

    assert traced(preset("fig3")) == 500.0
    assert "A=20.0" in repr(KineticParams(A=jnp.float32(20.0)))
    assert "A=20.0" in repr(KineticParams(A=np.float64(20.0)))


def _git_head() -> str | None:
    if shutil.which("git") is None:
        return None
    out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                         text=True, check=False)
    return out.stdout.strip() if out.returncode == 0 else None


def test_provenance_records_versions_device_and_precision(tmp_path):
    record = io.provenance()
    assert set(record) == {"jaxtissue", "git_commit", "jax", "device", "precision", "devices",
                           "processes", "threads"}
    assert record["devices"] == jax.device_count() and record["processes"] == 1
    assert record["threads"]["xla_flags"] == os.environ.get("XLA_FLAGS")
    # The core this process was pinned to is one it may run on.
    core = record["threads"]["pinned_core"]
    assert core is None or os.sched_getaffinity(0) == {core}
    assert record["jaxtissue"] == _pyproject_version()
    assert record["jax"] == jax.__version__
    assert record["device"] == str(jax.devices()[0])
    assert record["precision"] == "float32"
    with jax.enable_x64(True):
        assert io.provenance()["precision"] == "float64"
    assert io.provenance()["precision"] == "float32"
    assert json.loads(io.write_json(tmp_path / "run.json", record).read_text()) == record


def test_provenance_git_commit_of_this_checkout():
    head = _git_head()
    assert io.provenance()["git_commit"] == head
    assert head is None or len(head) == 40


def test_provenance_git_commit_is_none_outside_a_checkout(tmp_path, monkeypatch):
    # A copy of the module outside any repository.
    monkeypatch.setattr(io, "__file__", str(tmp_path / "io.py"))
    assert io.provenance()["git_commit"] is None
    # A copy that sits, untracked, inside some other repository (a venv in a project's tree).
    if shutil.which("git") is not None:
        repo = tmp_path / "project"
        (repo / "site").mkdir(parents=True)
        subprocess.run(["git", "init", "-q", str(repo)], check=True)
        # With a commit there, only the tracked-file check keeps it from being reported.
        subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t",
                        "commit", "-q", "--allow-empty", "-m", "start"], check=True)
        (repo / "site" / "io.py").write_text("")
        monkeypatch.setattr(io, "__file__", str(repo / "site" / "io.py"))
        assert io.provenance()["git_commit"] is None


def test_provenance_never_fails_without_git(monkeypatch):
    monkeypatch.setenv("PATH", "")
    record = io.provenance()
    assert record["git_commit"] is None and record["jaxtissue"] == jaxtissue.__version__
