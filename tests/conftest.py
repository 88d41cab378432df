"""Shared test set-up: slow runs are opt-in, and settled packings go to a per-session cache."""

import os

import pytest


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False,
                     help="also run tests marked slow (long physics validation)")


def pytest_configure(config):
    if not os.environ.get("HOPPERFLOW_CACHE"):
        import tempfile

        os.environ["HOPPERFLOW_CACHE"] = tempfile.mkdtemp(prefix="hopperflow-test-cache-")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow") or "slow" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
