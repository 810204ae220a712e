"""Fixtures for the rig tests: configs from the repository's configs/, a running simulated rig."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from rig.config import load_rig_config

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


@pytest.fixture(autouse=True)
def _quiet_pymodbus():
    # pymodbus logs each timeout we provoke at ERROR; the tests check our own errors instead
    logger = logging.getLogger("pymodbus")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    yield
    logger.setLevel(level)


def sim_config(*overrides, name: str = "rig-sim.toml"):
    """The simulated rig config with ``KEY=VALUE`` overrides."""
    return load_rig_config(CONFIGS / name, list(overrides))


@pytest.fixture
def tcp_config():
    return sim_config()


@pytest.fixture
def serial_config():
    return sim_config(name="rig-sim-serial.toml")
