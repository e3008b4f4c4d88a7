"""A non-editable install works on its own: a wheel built from this tree carries the packaged
data, installs without a warning, and its console scripts run from the repository's root
against the installed copy, not the source tree (slow: it builds a wheel and a venv)."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = [
    "odocal/schemas/serial_vectors.json",
    "odocal/schemas/bus_examples.json",
    "odocal/simswarm/scenarios/seed-fleet.toml",
    "odocal/simswarm/scenarios/default.toml",
]


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)


def _warnings(text: str) -> list[str]:
    """Warning lines, less pip's notes on this machine's extra package indexes."""
    return [
        ln
        for ln in text.splitlines()
        if "warning" in ln.lower() and "is ignored: it is neither a file nor a directory" not in ln
    ]


@pytest.mark.slow
def test_a_wheel_installs_cleanly_and_runs_from_the_repository_root(tmp_path) -> None:
    built = _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(tmp_path), str(ROOT)]
    )
    assert built.returncode == 0, built.stderr
    assert not _warnings(built.stdout + built.stderr), built.stderr
    (wheel,) = tmp_path.glob("odocal-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert set(DATA) <= names and "odocal/commandline.py" in names
    assert not any(n.startswith(("schemas/", "src/")) for n in names), "files outside odocal/"

    venv = tmp_path / "venv"
    assert _run([sys.executable, "-m", "venv", str(venv)]).returncode == 0
    installed = _run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "--no-deps", str(wheel)]
    )
    assert installed.returncode == 0 and not _warnings(installed.stdout + installed.stderr)
    # the dependencies from this environment; odocal itself only from the venv (a PYTHONPATH
    # directory's .pth files, this tree's editable install among them, are not read)
    env = {**os.environ, "PYTHONPATH": sysconfig.get_paths()["purelib"]}
    import odocal

    for prog in ("odocal-agent", "odocal-coordinator", "odocal-sim"):
        done = _run([str(venv / "bin" / prog), "--version"], env=env, cwd=ROOT)
        assert done.stdout == f"{prog} {odocal.__version__}\n", done.stderr
    where = _run([str(venv / "bin" / "odocal-sim"), "scenarios", "seed-fleet"], env=env, cwd=ROOT)
    assert where.stdout.strip().startswith(str(venv)), where.stdout + where.stderr
    probe = "import odocal.coordinator.cli as c, odocal.schemas.serial_vectors as v; "
    probe += "print(c.__file__); print(len(v.golden_messages()))"
    done = _run([str(venv / "bin" / "python"), "-c", probe], env=env, cwd=ROOT)
    path, n = done.stdout.split()
    assert path.startswith(str(venv)) and int(n) > 10, done.stderr
    helped = _run([str(venv / "bin" / "python"), "-m", "odocal.coordinator.cli", "--help"],
                  env=env, cwd=ROOT)  # fmt: skip
    assert helped.returncode == 0 and helped.stdout.startswith("usage: odocal-coordinator")


@pytest.mark.slow
def test_an_editable_install_prints_no_setuptools_warning(tmp_path) -> None:
    """The src layout: a plain ``.pth`` for ``src/``, not setuptools' import hook, which warns
    about folders named like the package however the tree is laid out."""
    venv = tmp_path / "venv"
    assert subprocess.run([sys.executable, "-m", "venv", str(venv)]).returncode == 0
    done = _run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "--no-deps", "-e", str(ROOT)]
    )
    assert done.returncode == 0, done.stderr
    assert not _warnings(done.stdout + done.stderr), done.stdout + done.stderr
    (pth,) = (venv / "lib").glob("python3*/site-packages/__editable__.odocal-*.pth")
    assert pth.read_text().strip() == str(ROOT / "src")
