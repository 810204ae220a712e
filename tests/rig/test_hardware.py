"""Real-rig checks, opt-in: ``pytest tests/rig --hardware configs/rig-az.toml``.  Skipped by default."""

import pytest

from rig.config import load_rig_config
from rig.launch import open_rig

from tests.rig.conftest import CONFIGS


def test_real_config_validates_and_reports_a_missing_port():
    cfg = load_rig_config(CONFIGS / "rig-az.toml")
    assert not cfg.simulated and cfg.vise.profile.name == "oriental-az-direct-data"
    assert cfg.vise.steps_per_mm == pytest.approx(500.0)
    # on this machine (no drive attached) the port is missing: one clear message, nothing moves
    cfg = load_rig_config(CONFIGS / "rig-az.toml", ["vise.link.url='/dev/bendlab-no-such-port'"])
    with pytest.raises(Exception) as exc:
        open_rig(cfg)
    assert "rig-az.toml" in str(exc.value) and "key 'vise.link'" in str(exc.value)


@pytest.mark.hardware
def test_hardware_answers(request):
    cfg = load_rig_config(request.config.getoption("--hardware"))
    with open_rig(cfg) as s:
        st = s.vise.status()
        assert st.ready, st
        r = s.force.read()
        assert r.unit == "N"
