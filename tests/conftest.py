"""Shared fixtures. The paper's TP model is built once per test session (per xdist worker), into a cache that is
private to the session, so that every surrogate experiment of the tests reuses it. A test that uses one of
``SLOW_FIXTURES`` (the whole report, the paper's TP model, its design and certificate) is marked slow: left out by
default (pyproject's addopts), run by .ci/run's second step (``python3 -m pytest -n 2 -m slow``)."""

import os
import tempfile

import pytest

os.environ["TESTBED_CACHE"] = tempfile.mkdtemp(prefix="testbed-cache-")

from testbed.tp import transform as _transform  # noqa: E402

#: fixtures that make a test long: tests/test_report.py's ``report`` builds the whole report; ``paper_design``
#: designs the paper's controller by LMIs (about 9 s of CPU per worker) and test_certificate.py's ``shipped``
#: certifies it twice (Lyapunov-Krasovskii LMIs, about 15 s); ``paper_transform`` builds the paper's TP model (137
#: identifications, about 10 s of CPU on each worker that needs it: in the default step it was a sixth of the
#: README command's time, and the second step's other worker has the room while the report's keeps one busy)
SLOW_FIXTURES = {"report", "paper_design", "shipped", "paper_transform"}


#: the longest integration tests of the default run (about 0.7-3.7 s each on a quiet core, measured with
#: ``pytest -n 2 --durations=70``), run by .ci/run's second step: there the report's fixture keeps one worker busy
#: for over a minute while the other has room for them, so the second step takes no longer and the README's
#: command stays under a minute (file::function, every parameter of it)
SLOW_TESTS = {
    "test_exactness.py::test_random_delay_per_control_step_matches_method_of_steps",
    "test_exactness.py::test_shortest_grid_delay_needs_and_gets_a_finer_physics_step",
    "test_layout.py::test_old_module_names_are_deprecated_aliases_of_the_new_ones",
    "test_run_faults.py::test_sigterm_is_handled_like_sigint",
    "test_live.py::test_live_equals_simulated_given_its_network_virtual_wall",
    "test_live.py::test_a_device_that_stops_answering_mid_run_stops_the_loop",
    "test_transform.py::test_cli_transform_writes_model_json_and_figures",
    "test_transform.py::test_identified_poles_follow_the_exact_roots_over_the_whole_grid",
    "test_transform.py::test_a_corrupt_entry_is_rebuilt",
    "test_bilateral.py::test_the_plan_compiles_a_sweeps_one_scene_once",
    "test_bilateral.py::test_contact_roots_with_damping_injection_solve_the_hand_equation",
    "test_network_recording.py::test_verify_compares_the_log_and_plot_draws_it",
    "test_cli.py::test_run_off_a_terminal_says_one_line_per_finished_point_and_draws_no_bar",
    "test_zwidth.py::test_testbed_zwidth_runs_its_cells_on_the_sweep_engine",
    "test_certificate.py::test_scalar_loop_matches_a_hand_written_lmi_and_the_sharp_three_halves_bound",
    "test_certificate.py::test_a_range_past_the_constant_delay_margin_is_never_certified",
    "test_network_probe.py::test_losses_duplicates_and_reordering_on_each_leg",
    "test_network_probe.py::test_sigterm_drops_the_session_and_the_listener_stops_cleanly",
    "test_plot.py::test_plot_a_surrogate_recording",
    "test_control.py::test_device_closed_loop_step_against_method_of_steps",
    "test_control.py::test_largest_stable_delay_is_the_analytic_margin",
    "test_bad_input.py::test_sweep_of_the_maximum_size_is_checked_in_linear_time",
    "test_rate_surrogate.py::test_conformity_rows_and_answer",
    "test_experiment.py::test_loading_and_the_workers_preload_import_no_heavy_package",
    "test_experiment.py::test_cli_process_exit_code_and_no_traceback",
    "test_config_schema.py::test_the_reference_generator_refuses_an_option_like_path_in_one_line",
    "test_bilateral.py::test_loading_a_bilateral_experiment_compiles_no_scene",
    "test_network_probe.py::test_an_offset_and_drifting_listener_clock_is_recovered",
    "test_live.py::test_view_streams_every_tick_to_the_viewer_function",
    "test_live.py::test_a_port_in_use_and_an_unanswering_device_are_one_line",
    "test_control.py::test_tdpa_two_port_keeps_the_loop_stable_past_the_margin",
    "test_identify.py::test_consistency_under_white_output_noise_and_arx_bias",
    "test_zwidth.py::test_the_stiffness_edge_from_the_curve_is_the_bisection_of_the_roots_and_damping_raises_it",
    "test_device3.py::test_phantom_joint_servo_matches_the_linearized_sampled_loop",
}


def pytest_collection_modifyitems(config, items):
    """Mark slow every test that uses a fixture of ``SLOW_FIXTURES`` or is one of ``SLOW_TESTS``."""
    for item in items:
        where = f"{item.path.name}::{getattr(item, 'originalname', item.name)}"
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())) or where in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def paper_transform():
    """The full paper transformation (137 delays, 2 states, CNO, 3 kept), saved where "auto" surrogates look."""
    config = _transform.load_config()
    result = _transform.transform(config)
    entry = _transform.cache_entry(config)
    _transform.write_outputs(result, entry)
    return result, entry / "tpmodel.npz"


@pytest.fixture(scope="session")
def paper_design(paper_transform):
    """The shipped paper design (experiments/tp_design.toml's settings) on the paper model: (model, controller),
    designed once per session (tests/test_control.py, tests/test_certificate.py)."""
    from testbed.control.design import DesignSettings, design
    from testbed.physics.plant import ImpedanceParams
    from testbed.tp import tpmodel

    model = tpmodel.load(paper_transform[1])
    return model, design(model, ImpedanceParams(1.0, 100.0, 2000.0),
                         DesignSettings(alpha=4.2, target=-4.2, feedforward="static_gain"))


@pytest.fixture
def mujoco_compiles(monkeypatch):
    """Every MuJoCo compile in this process from now on counted (``MjSpec.compile``, which every scene and device
    file of the testbed goes through, and ``MjModel.from_xml_*``): ``mujoco_compiles["n"]``."""
    import mujoco

    count = {"n": 0}
    spec_compile = mujoco.MjSpec.compile

    def counted(self, *args, **kwargs):
        count["n"] += 1
        return spec_compile(self, *args, **kwargs)

    monkeypatch.setattr(mujoco.MjSpec, "compile", counted)
    for name in ("from_xml_string", "from_xml_path"):
        original = getattr(mujoco.MjModel, name)

        def counted_xml(*args, _original=original, **kwargs):
            count["n"] += 1
            return _original(*args, **kwargs)

        monkeypatch.setattr(mujoco.MjModel, name, staticmethod(counted_xml))
    return count
