"""The distribution: ``python -m build`` makes an sdist and a wheel, and the wheel works in
a fresh virtual environment outside the repository.

Default run: the fresh venv sees the dev venv's dependencies through a ``.pth`` line while
the wheel itself is installed with ``--no-deps``, so what runs is the wheel's own
contents (its modules, presets, scenarios, dashboard files); the commands run from a folder
outside the repository. ``@slow``: a full install of the wheel's dependencies.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest

import ehakit

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DATA = (
    "ehakit/py.typed",
    "ehakit/presets/table1-low-leak.toml",
    "ehakit/scenarios/fast-light.toml",
    "ehakit/runtime/dashboard/static/index.html",
)


def _run(args, cwd, env=None, timeout=900) -> subprocess.CompletedProcess:
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip
    assert done.returncode == 0, f"{args}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "build", "--outdir", str(out), str(ROOT)], cwd=ROOT)
    wheels, sdists = sorted(out.glob("*.whl")), sorted(out.glob("*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1
    return {"wheel": wheels[0], "sdist": sdists[0]}


def _fresh_env(tmp: Path, wheel: Path, *, borrow_dependencies: bool) -> tuple[Path, dict]:
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp)
    python = venv / "bin" / "python"
    if borrow_dependencies:
        purelib = subprocess.run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
        # Appended after the venv's own site-packages: the wheel's ehakit comes first, and
        # the dev venv's editable ehakit is not importable (its .pth is not processed).
        Path(purelib, "dev-dependencies.pth").write_text(sysconfig.get_paths()["purelib"])
        deps = ["--no-deps"]
    else:
        deps = []
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet",
          *deps, str(wheel)], cwd=tmp)  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return venv, env


def test_wheel_and_sdist_hold_the_package_data(dist):
    names = set(zipfile.ZipFile(dist["wheel"]).namelist())
    assert all(n in names for n in PACKAGE_DATA), sorted(set(PACKAGE_DATA) - names)
    assert not any(n.startswith(("tests/", "docs/", "benchmarks/")) for n in names)
    with tarfile.open(dist["sdist"]) as sdist:
        members = {m.name.split("/", 1)[1] for m in sdist.getmembers() if "/" in m.name}
    assert all(f"src/{n}" in members for n in PACKAGE_DATA)
    assert f"ehakit-{ehakit.__version__}-py3-none-any.whl" == dist["wheel"].name


def _check_commands(venv: Path, env: dict, work: Path) -> None:
    exe = str(venv / "bin" / "ehakit")
    where = _run([str(venv / "bin" / "python"), "-c", "import ehakit; print(ehakit.__file__)"],
                 cwd=work, env=env).stdout.strip()  # fmt: skip
    assert Path(where).is_relative_to(venv), where  # the wheel's copy, not the repository's
    assert _run([exe, "--version"], cwd=work, env=env).stdout.split() == [
        "ehakit",
        ehakit.__version__,
    ]
    listing = _run([exe, "list"], cwd=work, env=env).stdout
    for name in ("esmobc", "pid", "fast-light", "slow-heavy", "table1-low-leak", "paper-rig"):
        assert name in listing, name
    out = work / "results"
    _run([exe, "reproduce", "--out", str(out)], cwd=work, env=env)
    doc = json.loads((out / "results.json").read_text())
    assert set(doc["scenarios"]) == {"slow-light", "slow-heavy", "fast-light"}
    assert (out / "report.html").stat().st_size > 10_000
    static = _run([str(venv / "bin" / "python"), "-c",
                   "from importlib import resources; print(resources.files("
                   "'ehakit.runtime.dashboard') / 'static' / 'index.html')"],
                  cwd=work, env=env).stdout.strip()  # fmt: skip
    assert Path(static).is_file() and Path(static).is_relative_to(venv)


def test_wheel_runs_in_a_fresh_environment_outside_the_repository(dist, tmp_path):
    venv, env = _fresh_env(tmp_path, dist["wheel"], borrow_dependencies=True)
    work = tmp_path / "elsewhere"
    work.mkdir()
    _check_commands(venv, env, work)


@pytest.mark.slow
def test_wheel_installs_with_its_dependencies_and_runs(dist, tmp_path):
    """The wheel's declared dependencies are enough (installed from the package index)."""
    venv, env = _fresh_env(tmp_path, dist["wheel"], borrow_dependencies=False)
    work = tmp_path / "elsewhere"
    work.mkdir()
    _check_commands(venv, env, work)
