"""Shared pytest options.  Hardware tests are opt-in: ``pytest --hardware configs/rig-real.toml``."""

import pytest


def pytest_addoption(parser):
    parser.addoption("--hardware", default=None, metavar="RIG_TOML",
                     help="run the tests marked 'hardware' against the rig described by this config")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--hardware"):
        return
    skip = pytest.mark.skip(reason="needs a real rig: pass --hardware RIG_TOML")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)
