"""The registry of the kinds of transformation, and the one loader of transform files.

``KINDS`` maps each ``[transform] kind`` to its ``settings.TransformKind`` (build, files, checks, domain, the
lines ``testbed transform`` prints, its figures): the planning step, the cache, the report and the command line
dispatch through the kind a config carries (``TransformConfig.transformation``) and never branch on its name.
``load_config`` reads a transform file once and ``config_from_mapping`` validates a table already read (an
experiment's inline ``[surrogate.transform]``, a recording's).

Adding a kind (docs/transformation.md, "Adding a kind"): its keys as a table in
``schema.TRANSFORM_KIND_TABLES``, its module defining ``KIND``, and one entry below.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from testbed.config.load import apply_overrides, read_toml, shipped_experiment
from testbed.tp import bilateral_kind, grid_kind, network_model, pose_kind, structured
from testbed.tp.settings import TransformConfig, TransformKind, parse

KINDS: dict[str, TransformKind] = {kind.name: kind for kind in (
    grid_kind.KIND,   # the paper's: grid identification, HOSVD, hull (the default)
    structured.KIND,  # the structured (transport) models, scheduled by tau or by (tau, tau')
    network_model.KIND,  # the transport held between packet arrivals and re-mapped at each
    bilateral_kind.KIND,  # the bilateral loop's model, scheduled by its two delays
    pose_kind.KIND,  # the PHANToM's model, scheduled by the delay and the pose (q2, q3)
)}
"""Every kind of transformation, by its ``[transform] kind``."""

DEFAULT_FILE = "paper_transform.toml"
"""The transform file of ``load_config()`` without a path: the paper's settings, shipped."""


def config_from_mapping(raw: Mapping[str, Any], source: str) -> TransformConfig:
    """Validate a raw transform configuration (as read from TOML) of any kind; errors name ``source``."""
    return parse(raw, source, KINDS)


def load_config(path: str | Path | None = None, overrides=()) -> TransformConfig:
    """Read a transform TOML file once (default: the shipped ``experiments/paper_transform.toml``) and validate
    it; ``overrides``: ``key=value`` strings or (key, value) pairs applied first."""
    path = Path(path) if path is not None else shipped_experiment(DEFAULT_FILE)
    raw = read_toml(path)
    apply_overrides(raw, overrides)
    return config_from_mapping(raw, str(path))
