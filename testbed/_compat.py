"""The flat module names of testbed 0.1 (``testbed.record``, ``testbed.tpmodel``, ...) as aliases of the modules
that now hold them (``testbed.io.record``, ``testbed.tp.tpmodel``, ...).

``import testbed.record`` keeps working and returns the very same module object as ``import testbed.io.record``;
the first import of an old name warns with a ``DeprecationWarning`` naming the new one. New code imports the new
names.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

#: old flat name -> the module that replaces it
ALIASES = {
    "plant": "testbed.physics.plant",
    "profiles": "testbed.physics.profiles",
    "inputs": "testbed.physics.inputs",
    "device": "testbed.physics.device",
    "identify": "testbed.ident.identify",
    "hosvd": "testbed.tp.hosvd",
    "hull": "testbed.tp.hull",
    "tpmodel": "testbed.tp.tpmodel",
    "transform": "testbed.tp.transform",
    "estimator": "testbed.online.estimator",
    "surrogate": "testbed.online.surrogate",
    "experiment": "testbed.config.experiment",
    "runner": "testbed.execution.runner",
    "metrics": "testbed.execution.metrics",
    "verify": "testbed.execution.verify",
    "record": "testbed.io.record",
    "provenance": "testbed.io.provenance",
    "figures": "testbed.report.figures",
    "paper": "testbed.report.paper",
}


class _AliasLoader(importlib.abc.Loader):
    def __init__(self, target: str) -> None:
        self.target = target

    def create_module(self, spec):  # noqa: ANN001 - importlib protocol
        return importlib.import_module(self.target)

    def exec_module(self, module) -> None:  # noqa: ANN001 - the target module is already executed
        pass


class _AliasFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):  # noqa: ANN001 - importlib protocol
        prefix, _, name = fullname.partition(".")
        if prefix != "testbed" or name not in ALIASES:
            return None
        new = ALIASES[name]
        warnings.warn(f"{fullname} is deprecated: import {new}", DeprecationWarning, stacklevel=3)
        return importlib.util.spec_from_loader(fullname, _AliasLoader(new))


def install() -> None:
    """Put the alias finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _AliasFinder) for f in sys.meta_path):
        sys.meta_path.append(_AliasFinder())
