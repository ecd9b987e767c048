"""Experiments as TOML: validation, sweeps, overrides, and bad input at the CLI."""

import subprocess
import sys
import textwrap

import pytest

from testbed import load_experiment
from testbed.cli import main
from testbed.errors import ConfigError
from testbed.execution.experiment import from_config, shipped_experiment

GOOD = """
name = "probe"
seed = 1
[plant]
m = 1.0
b = 100.0
k = 2000.0
[run]
duration = 0.05
[input]
kind = "step"
amplitude = 1.0
time = 0.01
[delay]
kind = "constant"
value = 0.01
"""


def write(tmp_path, text, name="exp.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_shipped_fig4_experiment():
    exp = load_experiment(shipped_experiment("fig4_step_delays.toml"))
    runs = exp.runs()
    assert [r.delay.value for r in runs] == [0.0, 0.02, 0.04, 0.06, 0.07, 0.075]
    assert all(r.input.amplitude == 1.0 and r.input.time == 0.1 for r in runs)
    assert len({r.name for r in runs}) == 6


def test_resolved_config_rebuilds_the_same_experiment(tmp_path):
    exp = load_experiment(write(tmp_path, GOOD))
    assert exp.config["device"]["control_dt"] == 0.001  # defaults are filled in
    assert from_config(exp.config) == exp


def test_sweep_is_a_cartesian_product_in_file_order(tmp_path):
    path = write(tmp_path, GOOD + '\n[sweep]\n"delay.value" = [0.01, 0.02]\n"plant.b" = [50.0, 100.0, 150.0]\n')
    runs = load_experiment(path).runs()
    assert [(r.delay.value, r.plant.b) for r in runs] == [(d, b) for d in (0.01, 0.02) for b in (50.0, 100.0, 150.0)]


def test_overrides_and_derived_seeds(tmp_path):
    path = write(tmp_path, GOOD.replace('kind = "constant"\nvalue = 0.01', 'kind = "uniform"\nlo = 0.001\nhi = 0.01'))
    exp = load_experiment(path, ["plant.m=2", "input.amplitude=0.5"])
    assert exp.plant.m == 2.0 and exp.input.amplitude == 0.5
    assert isinstance(exp.delay.seed, int) and exp.config["delay"]["seed"] == exp.delay.seed
    assert load_experiment(path).delay.seed == exp.delay.seed  # derived from the top-level seed, reproducibly
    other = load_experiment(path, ["seed=2"])
    assert other.delay.seed != exp.delay.seed


BAD = [
    ("malformed", "name = \n[plant", "malformed TOML"),
    ("unknown top", GOOD + "\ncolour = 3\n", "colour: unknown key"),
    ("unknown key", GOOD.replace("k = 2000.0", "k = 2000.0\nstiffnes = 1.0"), "plant.stiffnes: unknown key"),
    ("unknown kind key", GOOD.replace("time = 0.01", "time = 0.01\nfreq = 3"), "input.freq: unknown key"),
    ("wrong type", GOOD.replace("m = 1.0", 'm = "heavy"'), "plant.m = 'heavy': expected a number"),
    ("m zero", GOOD.replace("m = 1.0", "m = 0.0"), "plant.m"),
    ("b negative", GOOD.replace("b = 100.0", "b = -1.0"), "plant.b"),
    ("k negative", GOOD.replace("k = 2000.0", "k = -5.0"), "plant.k"),
    ("timestep", GOOD + "\n[device]\ncontrol_dt = 0.0\n", "device.control_dt"),
    ("duration", GOOD.replace("duration = 0.05", "duration = -1.0"), "run.duration"),
    ("negative delay", GOOD.replace("value = 0.01", "value = -0.01"), "delay.value"),
    ("above capacity", GOOD + "\n[device]\nbuffer_capacity = 0.005\n", "buffer_capacity"),
    ("unknown kind", GOOD.replace('kind = "constant"', 'kind = "gaussian"'), "delay.kind = 'gaussian'"),
    ("no seed", GOOD.replace("seed = 1\n", "").replace('kind = "step"\namplitude = 1.0\ntime = 0.01',
                                                       'kind = "prbs"'), "input.seed: required"),
    ("bad sweep", GOOD + '\n[sweep]\n"delay.value" = [0.01, -0.5]\n', "sweep.delay.value = -0.5"),
    ("missing input", GOOD.replace('[input]\nkind = "step"\namplitude = 1.0\ntime = 0.01', ""), "input: required"),
]


@pytest.mark.parametrize("label, text, expected", BAD, ids=[b[0] for b in BAD])
def test_bad_experiments_exit_2_with_one_line_and_no_files(tmp_path, capsys, label, text, expected):
    path = write(tmp_path, text)
    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert expected in err and str(path) in err, err
    assert not out.exists() or not any(out.iterdir())


def test_missing_file_and_bad_override(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    err = capsys.readouterr().err
    assert "nope.toml: no such file" in err and err.count("\n") == 1
    assert main(["run", str(write(tmp_path, GOOD)), "--set", "plant.mass=3", "--out", str(tmp_path / "o")]) == 2
    assert "plant.mass: unknown key" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_config_error_is_a_value_error(tmp_path):
    with pytest.raises(ValueError):
        load_experiment(write(tmp_path, GOOD.replace("m = 1.0", "m = -1.0")))
    with pytest.raises(ConfigError, match="plant.m = -1.0"):
        load_experiment(write(tmp_path, GOOD.replace("m = 1.0", "m = -1.0")))


def test_cli_process_exit_code_and_no_traceback(tmp_path):
    path = write(tmp_path, GOOD.replace("m = 1.0", "m = -1.0"))
    proc = subprocess.run([sys.executable, "-m", "testbed", "run", str(path), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr
    assert "plant.m = -1.0: must be in [1e-06, 1e+06] (kg)" in proc.stderr
    assert not (tmp_path / "o").exists()


#: packages that take seconds to import and that loading an experiment, or a worker's preload, does not need
HEAVY = ("scipy.signal", "scipy.stats", "scipy.linalg", "scipy.special", "control", "matplotlib", "rerun")


@pytest.mark.parametrize(("what", "code"), [
    ("loading", "import testbed; [testbed.load_experiment(shipped_experiment(n)) for n in ('bilateral_step.toml', "
                "'fig4_step_delays.toml', 'network_jitter.toml', 'zwidth_position_force.toml')]"),
    ("the pool's preload", "import testbed.sweep.local, testbed.sweep.point"),
])
def test_loading_and_the_workers_preload_import_no_heavy_package(what, code):
    """SciPy's signal, stats, linalg and special packages, python-control (which imports Matplotlib) and Rerun are
    imported by the functions that use them: loading and a worker's preload are MuJoCo, NumPy and the testbed."""
    probe = ("import sys\nfrom testbed.execution.experiment import shipped_experiment\n" + code + "\n"
             f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, check=True)
    assert proc.stdout.strip() == "", f"{what} imported {proc.stdout.strip()}"


def test_the_time_estimate_counts_a_three_axis_servos_own_physics_steps():
    # the PHANToM's joint servo advances its own physics steps per servo period ("auto": ceil((b / m_tip) T /
    # SERVO_STEP)), which the delay buffer's plan does not count (substeps 1 there); the estimate counted those and
    # was 45x under the measured time (benchmarks/plan_estimate.py)
    from testbed.execution import plan as _plan
    from testbed.physics import device3, servo3

    def estimate(*extra):
        exp = load_experiment(shipped_experiment("phantom_servo.toml"), ["run.duration=1.0", *extra])
        return exp, _plan.plan(exp).runs[0]

    exp, auto = estimate()
    setup = device3.setup_of(exp.device, exp.environment)
    assert setup is not None and auto.physics.substeps == 1
    sub = servo3.substeps(exp.plant, exp.device, setup.pose, setup.model)
    assert sub > 10  # the linkage's damping over its tip mass at 1 kHz
    assert auto.estimated_s == pytest.approx(estimate(f"device.substeps={sub}")[1].estimated_s, rel=1e-12)
    # each physics step of the servo's period counts, 1000 control steps of ten more each
    ten, twenty = estimate("device.substeps=10")[1], estimate("device.substeps=20")[1]
    assert twenty.estimated_s - ten.estimated_s == pytest.approx(1000 * 10 * _plan.STEP_COST_S["linkage"], rel=1e-9)
