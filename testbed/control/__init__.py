"""Control in the loop: LMI-designed delay-scheduled controllers on the TP model (``design``), the designed
controller as a file with its exact delayed closed loop (``closedloop``: ``load``, ``gains``, ``closed_loop``),
exact verification (``verify``), the local controllers the device runs every control step (``laws``) and the
measures that compare them (``measures``)."""

from testbed.control.closedloop import Controller, load, save

__all__ = ["Controller", "load", "save"]
