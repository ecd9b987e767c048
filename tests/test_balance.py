"""The characteristic roots' balancing without SciPy: ``dde.balance_scale`` against LAPACK's (through SciPy), and a
plain run that therefore imports no SciPy at all."""

import subprocess
import sys

import numpy as np
import scipy.linalg

from testbed.physics import dde


def test_the_balancing_is_lapacks():
    # random sizes, entries over 16 decades, zeros (rows or columns that cannot be balanced) and integer entries
    # (norms that tie with a power of 2): the factors of LAPACK's dgebal without permutation, exactly
    rng = np.random.default_rng(0)
    for trial in range(600):
        n = int(rng.integers(1, 8))
        M = np.abs(rng.normal(size=(n, n))) * 10.0 ** rng.integers(-8, 9, size=(n, n))
        M[rng.random((n, n)) < 0.3] = 0.0
        if trial % 3 == 0:
            M = np.round(M)
        _, (ref, _) = scipy.linalg.matrix_balance(M, permute=False, separate=True)
        assert np.array_equal(dde.balance_scale(M), ref), M


def test_a_plain_run_imports_no_scipy(tmp_path):
    # the summary's exact margin was the one SciPy import of a plain recorded run (0.3 s a process)
    code = ("import sys, testbed\n"
            "from testbed.config.load import shipped_experiment\n"
            "exp = testbed.load_experiment(shipped_experiment('fig4_step_delays.toml'),\n"
            "                              ['run.duration=0.3', 'delay.value=0.02'])\n"
            "from testbed.execution.runner import run_one\n"
            f"r = run_one(exp.runs()[0], {str(tmp_path)!r})\n"
            "assert r.summary['margin']['rightmost'][1] > 0  # a delayed loop's root: the collocation ran\n"
            "print(sorted(m for m in sys.modules if m == 'scipy' or m.startswith('scipy.')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
