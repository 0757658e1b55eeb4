"""The package's own files, and the one way to find them.

The repository's ``configs/``, ``sim/`` and ``assets/`` ship inside the package as
``minequad/data/{configs,sim,assets}`` (symlinks in the source tree, copies in a wheel: see
pyproject.toml), so a name here is the file's path in the repository: ``resource("configs",
"mine.yaml")`` is ``configs/mine.yaml``. Every function returns a real file-system path, since
MuJoCo, OpenCV and torch open paths, and raises :class:`MissingResource` naming the file when the
installation lacks it.
"""

from __future__ import annotations

import atexit
import contextlib
from importlib.resources import as_file, files
from pathlib import Path, PurePosixPath

_extracted = contextlib.ExitStack()  # files copied out of a zipped install, removed at exit
atexit.register(_extracted.close)


class MissingResource(FileNotFoundError):
    """A file that should ship with minequad is not in this installation (a broken install)."""


def resource(*parts: str) -> Path:
    """A packaged file or directory by its repository path, e.g. ``resource("sim/vision60")``."""
    rel = PurePosixPath(*parts)
    if not rel.parts or rel.is_absolute() or ".." in rel.parts:
        raise ValueError(f"resource {str(rel)!r}: give a path inside the repository, e.g. configs/mine.yaml")
    t = files("minequad").joinpath("data", *rel.parts)
    if not (t.is_file() or t.is_dir()):
        raise MissingResource(f"{rel}: not in this minequad installation ({files('minequad')}); reinstall it")
    if isinstance(t, Path):  # an ordinary install or a checkout (through its links: the repository's file)
        return t.resolve()
    # A zip import: extract for the process's lifetime (directories need Python >= 3.12).
    return _extracted.enter_context(as_file(t))


def config_path(name: str) -> Path:
    """The shipped default config ``configs/<name>``, e.g. ``config_path("mine.yaml")``."""
    return resource("configs", name)


def presets_dir() -> Path:
    """``assets/mines/presets/``: the named mines of ``minequad mine generate --preset NAME``."""
    return resource("assets", "mines", "presets")


def niosh_dir() -> Path:
    """``assets/mines/niosh/``: the NIOSH course topologies (edge lists) and artifact layouts."""
    return resource("assets", "mines", "niosh")


def model_path(name: str) -> Path:
    """A trained network's weights, ``assets/models/<name>``, e.g. ``model_path("artifact_segmenter.pt")``."""
    return resource("assets", "models", name)


def robot_model_dir(name: str) -> Path:
    """A robot's MuJoCo model directory ``sim/<name>/`` (its MJCF is ``<name>.xml`` there)."""
    return resource("sim", name)
