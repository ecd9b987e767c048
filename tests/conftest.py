"""Shared fixtures: the paper's TP model is built once per test session (per worker) and reused."""

import pytest

from testbed import transform as _transform


@pytest.fixture(scope="session")
def paper_transform(tmp_path_factory):
    """The full paper transformation (137 delays, 2 states, CNO, 3 kept), saved to a temporary directory."""
    config = _transform.load_config()
    result = _transform.transform(config)
    out = tmp_path_factory.mktemp("paper_transform")
    _transform.write_outputs(result, out)
    return result, out / "tpmodel.npz"
