"""The wheel carries the package's own files, and an installed minequad finds them (not the checkout's)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from minequad.resources import MissingResource, config_path, presets_dir, resource

ROOT = Path(__file__).resolve().parents[1]
# What a source build reads: pyproject.toml names README.md; src/minequad/data links to the rest.
SOURCES = ("pyproject.toml", "README.md", "src", "configs", "sim", "assets")


def _pip(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}  # offline
    r = subprocess.run([sys.executable, "-m", "pip", *args], capture_output=True, text=True, timeout=timeout,
                       env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    return r


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """``pip wheel .`` of a copy of the source tree (setuptools leaves build/ behind, stale files and all)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "tree"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, symlinks=True, ignore=ignore)
        else:
            shutil.copy2(p, src / name)
    _pip("wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"), str(src))
    (whl,) = (tmp / "dist").glob("minequad-*.whl")
    return whl


def test_the_wheel_carries_configs_models_presets_topologies_and_the_checkpoint(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"minequad/data/{p.relative_to(ROOT).as_posix()}"
                for d in ("configs", "sim", "assets/mines", "assets/models") for p in (ROOT / d).rglob("*")
                if p.is_file()}
    must = ("configs/mine.yaml", "sim/vision60/vision60.xml", "assets/mines/presets/small.yaml",
            "assets/mines/niosh/sr_edgelist.csv", "assets/models/artifact_segmenter.pt")
    assert {f"minequad/data/{m}" for m in must} <= expected
    assert expected <= names, sorted(expected - names)
    assert "minequad/resources.py" in names and "minequad/py.typed" in names
    # Shipped byte for byte (through the source tree's symlinks, not the links themselves).
    z = zipfile.ZipFile(wheel)
    assert z.read("minequad/data/assets/models/artifact_segmenter.pt") == (
        ROOT / "assets" / "models" / "artifact_segmenter.pt").read_bytes()


def test_resources_name_repository_paths_and_refuse_what_is_not_shipped():
    assert config_path("mine.yaml").read_text() == (ROOT / "configs" / "mine.yaml").read_text()
    assert resource("assets/mines/presets") == presets_dir() and (presets_dir() / "small.yaml").is_file()
    with pytest.raises(MissingResource, match=r"configs/nope\.yaml: not in this minequad installation"):
        config_path("nope.yaml")
    for bad in ("../pyproject.toml", "/etc/passwd", ""):
        with pytest.raises(ValueError, match="give a path inside the repository"):
            resource(bad)


@pytest.mark.slow
def test_the_installed_wheel_generates_a_preset_mine_and_explores_it_from_elsewhere(wheel, tmp_path):
    site = tmp_path / "site"
    _pip("install", "--no-deps", "--no-compile", "--target", str(site), str(wheel))
    work = tmp_path / "elsewhere"  # not the checkout: nothing may be found relative to it
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site), "COLUMNS": "400"}

    def run(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True, timeout=300)

    r = run(sys.executable, "-c", "import minequad, minequad.resources as r; print(minequad.__file__); "
            "print(r.presets_dir())")
    assert r.returncode == 0, r.stderr
    module, presets = map(Path, r.stdout.split())
    assert module.is_relative_to(site) and presets.is_relative_to(site), r.stdout
    r = run(sys.executable, "-m", "minequad.cli", "mine", "generate", "--preset", "small", "--out", "mine")
    assert r.returncode == 0, r.stderr
    assert (work / "mine" / "mine.json").is_file() and (work / "mine" / "world.xml").is_file()
    # The console script pip wrote; the run loads the packaged MJCF, configs and ERFNet checkpoint.
    r = run(str(site / "bin" / "minequad"), "explore", "--mine", "mine", "--duration", "3", "--out", "run")
    assert r.returncode == 0, r.stderr
    rep = json.loads((work / "run" / "report.json").read_text())
    assert rep["states"][0]["state"] == "START" and "distance_m" in rep
    assert (work / "run" / "recording.rrd").stat().st_size > 10_000
    # The detector's default checkpoint is the packaged one, and it loads.
    r = run(sys.executable, "-c", "from minequad.artifacts.config import SegmenterConfig as C; "
            "from minequad.artifacts.segment import Segmenter; "
            "Segmenter(C().checkpoint); print(C().checkpoint)")
    assert r.returncode == 0, r.stderr
    assert Path(r.stdout.strip()) == (
        site / "minequad" / "data" / "assets" / "models" / "artifact_segmenter.pt")
