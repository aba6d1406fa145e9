"""Where the samples shipped with loopgel live: the paper's scenes (``loopgel/scenes``) and the
design files (``loopgel/designs``), found through :mod:`importlib.resources`, so that an installed
wheel runs every command as a clone does (a clone's top-level ``scenes/`` and ``designs/`` are
links to the same folders)."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def _folder(name: str) -> Path:
    # wheels and editable installs are unpacked on disk, so the Traversable is a real folder
    return Path(str(files("loopgel") / name))


def scenes_dir() -> Path:
    """The folder of the paper's sample scenes (one TOML file per sample)."""
    return _folder("scenes")


def designs_dir() -> Path:
    """The folder of the shipped design files."""
    return _folder("designs")


def scene_path(name: str) -> Path:
    """The shipped scene ``name`` (with or without ``.toml``)."""
    stem = name[:-5] if name.endswith(".toml") else name
    return scenes_dir() / f"{stem}.toml"
