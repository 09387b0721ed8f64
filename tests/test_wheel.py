"""The wheel carries the shipped missions: built from a copy of the tree, installed into a folder
of its own, and run from another folder (`gcs-ptpf missions`, `gcs-ptpf check paper_flight`)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _copy_tree(dest: Path) -> Path:
    src = dest / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for name in ("gcs_ptpf", "sitl_mock", "mission_configs"):
        shutil.copytree(ROOT / name, src / name, symlinks=True, ignore=ignore)
    return src


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = _copy_tree(tmp)
    dist = tmp / "dist"
    # build isolation: pip fetches setuptools >= 77 (the SPDX `license`) from the package index
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist),
                            str(src)], capture_output=True, text=True, timeout=600)
    if build.returncode != 0 and "Could not find a version" in build.stderr + build.stdout:
        pytest.skip(f"no package index to fetch the build backend from: {build.stderr[-300:]}")
    assert build.returncode == 0, build.stderr
    assert "Deprecat" not in build.stderr, build.stderr  # e.g. setuptools on project.license
    (wheel,) = dist.glob("gcs_ptpf-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "gcs_ptpf/missions/paper_flight.toml" in names
    target = tmp / "site"
    inst = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                           str(target), str(wheel)], capture_output=True, text=True, timeout=300)
    assert inst.returncode == 0, inst.stderr
    return target


def _gcs(target: Path, cwd: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(target), GCS_PTPF_JIT="0")
    code = ("import gcs_ptpf, sys; assert gcs_ptpf.__file__.startswith(sys.argv[1]), gcs_ptpf.__file__; "
            "from gcs_ptpf.cli import main; raise SystemExit(main(sys.argv[2:]))")
    return subprocess.run([sys.executable, "-c", code, str(target), *argv], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_wheel_lists_the_shipped_missions(installed: Path, tmp_path: Path) -> None:
    r = _gcs(installed, tmp_path, "missions")
    assert r.returncode == 0, r.stderr
    for name in ("paper", "paper_flight", "paper_intent", "field_lawnmower"):
        assert any(line.split()[:1] == [name] for line in r.stdout.splitlines()), r.stdout
    assert str(installed.resolve()) in r.stdout  # found in the installed package, not the checkout


def test_wheel_checks_a_shipped_mission_by_name(installed: Path, tmp_path: Path) -> None:
    r = _gcs(installed, tmp_path, "check", "paper_flight", "--no-sim")
    assert r.returncode == 0, r.stderr
    assert "verdict: flyable" in r.stdout, r.stdout


def test_wheel_demo_default_mission_is_in_the_package(installed: Path, tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(installed), GCS_PTPF_JIT="0")
    code = "from gcs_ptpf.live.demo import MISSIONS; print(MISSIONS / 'paper_flight.toml')"
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=120)
    path = Path(r.stdout.strip())
    assert path.is_file() and str(path).startswith(str(installed.resolve())), r.stdout + r.stderr
