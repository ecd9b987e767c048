"""The cache of built TP models: one folder per settings hash under ``$TESTBED_CACHE/tpmodels`` (default
``~/.cache/testbed``), holding the pair ``tpmodel.*`` and the exact pair ``tpmodel_exact.*``.

Decisions:

- The folder is checked before any work (``outputs.check_folder``): ``TESTBED_CACHE`` naming a file (or a path
  through one), a model file's name taken by a directory, or a folder that refuses a new file (read-only) are
  one-line ConfigErrors naming the variable, the path and why, raised before the transformation runs. A
  read-only cache whose entry is complete is still used: only a build needs to write.
- A corrupt entry (unreadable or truncated file, content-hash mismatch, a missing half of a pair) or a stale one
  (built with other settings) is rebuilt in place: it is derived data named by the settings hash, the rebuild
  writes every file atomically, and nothing of the user's is replaced. ``lookup`` says which case it was.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from testbed.errors import ModelFileError
from testbed.tp.grid import Progress
from testbed.tp.outputs import MODEL_FILES, check_folder, write_outputs
from testbed.tp.pipeline import transform
from testbed.tp.settings import TransformConfig
from testbed.tp.tpmodel import TPModel, load

CACHE_VARIABLE = "TESTBED_CACHE"


def cache_dir() -> Path:
    """Where built TP models are cached: $TESTBED_CACHE, else ~/.cache/testbed."""
    root = os.environ.get(CACHE_VARIABLE)
    return Path(root) if root else Path.home() / ".cache" / "testbed"


def cache_entry(config: TransformConfig) -> Path:
    """The cache directory of the models built with ``config``'s settings."""
    return cache_dir() / "tpmodels" / config.settings_hash[:16]


@dataclass(frozen=True)
class CacheLookup:
    """What a folder holds for a config: ``status`` "reused" (``model`` and ``exact`` loaded), "missing",
    "stale" (built with other settings) or "corrupt" (``reason`` says what is wrong)."""

    directory: Path
    status: str
    reason: str = ""
    model: TPModel | None = None
    exact: TPModel | None = None


def _what(directory: str | Path | None) -> str:
    """How an error names the folder: the directory given, else the cache root and where it came from."""
    if directory is not None:
        return f"TP model directory {directory}"
    root = cache_dir()
    return f"{CACHE_VARIABLE}={root}" if os.environ.get(CACHE_VARIABLE) else f"the TP model cache {root}"


def lookup(config: TransformConfig, *, directory: str | Path | None = None, exact: bool = True) -> CacheLookup:
    """Read the models of ``config`` from ``directory`` (default: its cache entry) without building anything.
    A path that cannot be a cache folder at all (a file in the way, a directory where a model file goes) is a
    ConfigError; a damaged entry is reported as "corrupt", not raised. ``exact``: the entry holds the exact
    model pair too (the paper's transformation; a structured model, ``tp.structured``, has only ``tpmodel.*``)."""
    where = Path(directory) if directory is not None else cache_entry(config)
    files = MODEL_FILES if exact else MODEL_FILES[:2]
    check_folder(where, _what(directory), files, write=False)
    if not any((where / name).exists() for name in files):
        return CacheLookup(where, "missing")
    try:
        model = load(where)
        if model.metadata.get("settings_hash") != config.settings_hash:
            return CacheLookup(where, "stale", "built with other settings")
        return CacheLookup(where, "reused", model=model, exact=load(where / "tpmodel_exact") if exact else None)
    except ModelFileError as err:
        return CacheLookup(where, "corrupt", str(err))


def cached_models(config: TransformConfig, *, directory: str | Path | None = None,
                  progress: Progress | None = None) -> tuple[Path, TPModel, TPModel]:
    """The TP models of ``config`` and the directory holding them (``tpmodel.*``, ``tpmodel_exact.*``):
    ``directory`` (default: the cache entry of its settings hash) when models built with the same settings are
    there, else built and written there (atomically). A corrupt or stale entry is rebuilt; the folder is checked
    for writing before the build starts (module docstring). Returns (directory, model, exact model), each
    loaded once."""
    found = lookup(config, directory=directory)
    if found.status == "reused":
        return found.directory, found.model, found.exact
    check_folder(found.directory, _what(directory), MODEL_FILES)
    write_outputs(transform(config, progress=progress), found.directory)
    return found.directory, load(found.directory), load(found.directory / "tpmodel_exact")


def build_or_load(config: TransformConfig, *, directory: str | Path | None = None,
                  progress: Progress | None = None) -> TPModel:
    """The TP model of ``config``, reused from its cache entry (or ``directory``) or built there."""
    return cached_models(config, directory=directory, progress=progress)[1]
