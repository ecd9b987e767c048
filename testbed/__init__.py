"""testbed: a MuJoCo haptic testbed for force feedback under network delay.

Data flows one way, one module per stage:

- ``plant``: impedance parameters, delay margin, characteristic roots of the delayed loop;
- ``profiles``, ``inputs``: delay profiles tau(t) and operator forces F_h(t);
- ``device``: the MuJoCo slider behind MuJoCo's native delay buffer, stepped at the control rate;
- ``experiment``: TOML experiments, validated; ``runner``: headless runs; ``metrics``: figures of a trace;
- ``record``: every Rerun call (write, blueprint, read back).

Quick use::

    import testbed
    exp = testbed.load_experiment("experiments/fig4_step_delays.toml")
    results = testbed.run(exp, out_dir="runs/fig4")
    results[0].trace["x_device"], results[0].summary["step"]
"""

from .experiment import Experiment, load_experiment
from .runner import RunResult, run

__all__ = ["Experiment", "RunResult", "load_experiment", "run"]
__version__ = "0.1.0"
