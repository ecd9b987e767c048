"""testbed: a MuJoCo haptic testbed for force feedback under network delay.

Data flows one way, one module per stage:

- ``plant``: impedance parameters, delay margin, characteristic roots of the delayed loop;
- ``profiles``, ``inputs``: delay profiles tau(t) and operator forces F_h(t);
- ``device``: the MuJoCo slider behind MuJoCo's native delay buffer, stepped at the control rate;
- ``identify``: output-error identification and its continuous-time canonical realization;
- ``transform``, ``hosvd``, ``hull``, ``tpmodel``: the extended TP model transformation and its model file;
- ``estimator``, ``surrogate``: the estimated delay and the TP surrogate beside the device;
- ``experiment``, ``config``, ``runner``, ``metrics``: TOML experiments, headless runs, error norms;
- ``record``: every Rerun call (write, blueprint, read back); ``verify``: regression checks on recordings;
- ``report``, ``figures``, ``paper``: the paper's validation reproduced, its figures, its printed numbers.

Quick use::

    import testbed
    exp = testbed.load_experiment("experiments/table2_constant.toml")
    results = testbed.run(exp, out_dir="runs/table2")
    results[0].trace["x_device"], results[0].trace["x_surrogate"], results[0].summary["surrogate"]
"""

from .experiment import Experiment, load_experiment
from .runner import RunResult, run

__all__ = ["Experiment", "RunResult", "load_experiment", "run"]
__version__ = "0.1.0"
