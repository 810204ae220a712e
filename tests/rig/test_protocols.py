"""The simulated rig's session holds devices, a clock and hooks that satisfy the same ``rig.protocols`` as a
real rig's: the client code (the procedure, the campaign, the commands) cannot tell them apart."""

import pytest

from rig.camera import Camera
from rig.check import Operator
from rig.clock import WallClock
from rig.launch import open_rig
from rig.protocols import Clock, ForceSensor, SpecimenLoader, Vise
from rig.session import RigSession, open_session
from rig.sim.clock import ScaledClock

from tests.rig.conftest import sim_config


@pytest.mark.parametrize("name", ["rig-sim.toml", "rig-sim-serial.toml"])
def test_the_simulated_rig_satisfies_the_rigs_protocols(name):
    with open_rig(sim_config('camera.kind="sim"', name=name)) as s:
        assert isinstance(s, RigSession)
        assert isinstance(s.vise, Vise) and isinstance(s.force, ForceSensor)
        assert isinstance(s.clock, Clock) and isinstance(s.camera, Camera)
        assert isinstance(s.specimen_loader, SpecimenLoader) and s.specimen_loader.sample_id == "default"
        assert set(s.truth()) >= {"modulus_mpa", "deflection_mm"}
        operator = s.bench_operator
        assert all(callable(getattr(operator, m, None)) for m in Operator.__dict__ if not m.startswith("_"))
        assert set(s.endpoints()) == {"vise", "force"}


def test_both_clocks_are_clocks():
    assert isinstance(WallClock(), Clock) and isinstance(ScaledClock(10.0), Clock)


def test_a_simulated_config_is_not_opened_as_a_real_rig():
    """The core session never starts the simulator: a [sim] config goes through rig.launch.open_rig."""
    with pytest.raises(ValueError, match="rig.launch.open_rig"):
        open_session(sim_config())
