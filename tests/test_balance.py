"""The characteristic roots' balancing without SciPy: ``dde.balance_scale`` against LAPACK's (through SciPy), and a
plain run that therefore imports no SciPy at all."""

import subprocess
import sys

import numpy as np
import pytest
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


def test_the_balancing_is_lapacks_at_the_ends_of_the_range_and_refuses_a_nan():
    # entries near 2^+-500, where a plain sum of squares overflows or underflows and LAPACK's norms rescale, and a
    # pair that only a rescaled norm balances; a NaN is refused (SciPy refuses it too) rather than looped over
    rng = np.random.default_rng(1)
    cases = [np.array([[0.0, 1e300], [1e-300, 0.0]])]
    cases += [np.abs(rng.normal(size=(3, 3))) * 2.0 ** rng.integers(-500, 501, size=(3, 3)) for _ in range(200)]
    for M in cases:
        with np.errstate(invalid="ignore"):  # SciPy casts the huge factors to ints for its (unused) permutation
            _, (ref, _) = scipy.linalg.matrix_balance(M, permute=False, separate=True)
        assert np.array_equal(dde.balance_scale(M), ref), M
    with pytest.raises(ValueError, match="non-finite"):
        dde.balance_scale(np.array([[1.0, np.nan], [1.0, 2.0]]))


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
