"""The cache of built TP models: one folder per settings hash under ``$TESTBED_CACHE/tpmodels`` (default
``~/.cache/testbed``), holding the files of the config's kind of transformation (``TransformKind.files``: the
pair ``tpmodel.*``, and for the paper's grid kind the exact pair ``tpmodel_exact.*``). The cache is the same for
every kind: it builds and writes through the kind the config carries.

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
from testbed.tp.outputs import check_folder
from testbed.tp.settings import TransformConfig
from testbed.tp.tpmodel import BilateralTPModel, ModesTPModel, NetworkTPModel, RateTPModel, TPModel, load

#: a TP model of any kind, as ``tpmodel.load`` reads it
AnyTPModel = TPModel | RateTPModel | NetworkTPModel | BilateralTPModel | ModesTPModel

CACHE_VARIABLE = "TESTBED_CACHE"
PAIR = ("tpmodel.npz", "tpmodel.json")
EXACT_PAIR = ("tpmodel_exact.npz", "tpmodel_exact.json")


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
    model: AnyTPModel | None = None
    exact: TPModel | None = None


def _what(directory: str | Path | None) -> str:
    """How an error names the folder: the directory given, else the cache root and where it came from."""
    if directory is not None:
        return f"TP model directory {directory}"
    root = cache_dir()
    return f"{CACHE_VARIABLE}={root}" if os.environ.get(CACHE_VARIABLE) else f"the TP model cache {root}"


def _files(config: TransformConfig, exact: bool | None) -> tuple[str, ...]:
    """The files of ``config``'s entry: its kind's, or (``exact`` given) the pair with or without the exact one."""
    if exact is None:
        return tuple(config.transformation.files)
    return PAIR + (EXACT_PAIR if exact else ())


def lookup(config: TransformConfig, *, directory: str | Path | None = None,
           exact: bool | None = None) -> CacheLookup:
    """Read the models of ``config`` from ``directory`` (default: its cache entry) without building anything.
    A path that cannot be a cache folder at all (a file in the way, a directory where a model file goes) is a
    ConfigError; a damaged entry is reported as "corrupt", not raised. The entry holds the files of the config's
    kind (``exact``: True asks for the exact pair too, False for the model pair alone)."""
    where = Path(directory) if directory is not None else cache_entry(config)
    files = _files(config, exact)
    check_folder(where, _what(directory), files, write=False)
    if not any((where / name).exists() for name in files):
        return CacheLookup(where, "missing")
    try:
        model = load(where)
        if model.metadata.get("settings_hash") != config.settings_hash:
            return CacheLookup(where, "stale", "built with other settings")
        exact_model = load(where / "tpmodel_exact") if EXACT_PAIR[0] in files else None
        if exact_model is not None and not isinstance(exact_model, TPModel):
            return CacheLookup(where, "corrupt", "its exact model is not scheduled by the delay alone")
        return CacheLookup(where, "reused", model=model, exact=exact_model)
    except ModelFileError as err:
        return CacheLookup(where, "corrupt", str(err))


def cached_models(config: TransformConfig, *, directory: str | Path | None = None,
                  progress: Progress | None = None) -> tuple[Path, AnyTPModel, TPModel | None]:
    """The TP models of ``config`` and the directory holding them (the files of its kind): ``directory``
    (default: the cache entry of its settings hash) when models built with the same settings are there, else
    built by its kind and written there (atomically). A corrupt or stale entry is rebuilt; the folder is checked
    for writing before the build starts (module docstring). Returns (directory, model, exact model or None for
    a kind without one), each loaded once."""
    found = lookup(config, directory=directory)
    if found.status == "reused":
        assert found.model is not None
        return found.directory, found.model, found.exact
    kind = config.transformation
    check_folder(found.directory, _what(directory), kind.files)
    kind.write(kind.build(config, progress=progress), found.directory)
    again = lookup(config, directory=found.directory)
    if again.status != "reused" or again.model is None:
        raise ModelFileError(f"{found.directory}: the model just built cannot be read back ({again.reason})")
    return again.directory, again.model, again.exact


def build_or_load(config: TransformConfig, *, directory: str | Path | None = None,
                  progress: Progress | None = None) -> AnyTPModel:
    """The TP model of ``config`` (any kind), reused from its cache entry (or ``directory``) or built there."""
    return cached_models(config, directory=directory, progress=progress)[1]
