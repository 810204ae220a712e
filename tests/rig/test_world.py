"""The simulated world's physics against mechanics: relaxation at a fixed vise position, the elastic tables,
the axis profile, the load cell."""

import numpy as np
import pytest

import mechanics
from rig.sim.axis import SimAxis
from rig.sim.clock import ScaledClock
from rig.sim.world import SimWorld, SpecimenTable

from tests.rig.conftest import sim_config


class ManualClock:
    """A clock the test advances by hand (the world only reads it)."""

    time_scale = 1.0

    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, s):
        self.t += max(s, 0.0)


def test_fixed_position_relaxes_from_e0_to_e_inf():
    cfg = sim_config("sim.load_cell.noise_n=0.0", "sim.axis.backlash_mm=0.0")
    clock = ManualClock()
    world = SimWorld(cfg.sim, steps_per_mm=1600, clock=clock)
    world.load_specimen(mechanics.Tube.uniform(10.0, 2.0))
    target = cfg.sim.gap_mm + 15.0  # 15 mm past contact
    world.axis.move_to_steps(round(target * 1600), speed_steps_s=20 * 1600, accel_steps_s2=200 * 1600)
    clock.sleep(2.0)
    world.advance()
    assert world.deflection_mm == pytest.approx(15.0, abs=1e-3)
    i = mechanics.second_moment_mm4(10.0, 2.0)
    f_e0 = float(mechanics.force_for_deflection(15.0, length_mm=90.0, ei_nmm2=15.0 * i))
    f_inf = float(mechanics.force_for_deflection(15.0, length_mm=90.0, ei_nmm2=10.5 * i))
    # ~1 s of loading has already relaxed it a little below the instantaneous elastica
    assert f_inf < world.force_n < f_e0
    assert world.force_n > f_e0 - 0.35 * (f_e0 - f_inf)
    clock.sleep(60.0)  # 15 tau
    world.advance()
    assert world.force_n == pytest.approx(f_inf, rel=1e-4)
    assert world.sensor_n() == pytest.approx(f_inf + cfg.sim.load_cell.offset_n, rel=1e-4)
    world.tare()
    assert world.sensor_n() == pytest.approx(0.0, abs=1e-9)


def test_uniform_table_matches_the_closed_form():
    free = mechanics.Tube.uniform(6.0, 1.0).free_part(10.0)
    table = SpecimenTable(free)
    i = float(free.second_moment_mm4[0])
    for d in (0.3, 5.0, 30.0, 60.0, 66.0):
        exact = float(mechanics.force_for_deflection(d, length_mm=90.0, ei_nmm2=i))
        assert table.f(d) == pytest.approx(exact, rel=2e-4)
    assert table.f(0.0) == 0.0 and table.f(-1.0) == 0.0
    phi = float(mechanics.tip_angle_for_alpha(table.f(40.0) * 90.0**2 / i))
    assert table.tip_angle_rad(40.0) == pytest.approx(phi, rel=1e-3)


def test_reloading_a_specimen_is_cheap_and_resets_history():
    import time

    cfg = sim_config()
    world = SimWorld(cfg.sim, steps_per_mm=1600, clock=ScaledClock(100.0))
    s_mm = np.linspace(0, 100, 11)
    wall = np.interp(s_mm, [0, 100], [2.5, 1.0])
    tube = mechanics.Tube(100.0, s_mm, np.full(11, 10.0), mechanics.second_moment_mm4(10.0, wall), wall)
    world.load_specimen(tube, sample_id="a")
    t = time.perf_counter()
    for k in range(20):
        world.load_specimen(tube, sample_id=f"a{k}")
        world.load_specimen(mechanics.Tube.uniform(10.0, 2.0), sample_id=f"u{k}")
    assert time.perf_counter() - t < 1.0  # cached tables: no elastica solved again
    assert world.truth()["sample_id"] == "u19" and world.qlv.force_n == 0.0


def test_axis_profile_limits_and_backlash():
    ax = SimAxis(steps_per_mm=1600, max_speed_mm_s=10.0, max_accel_mm_s2=100.0, backlash_mm=0.1,
                 travel_mm=(-1.0, 100.0))
    ax.move_to_steps(10 * 1600, speed_steps_s=1e9, accel_steps_s2=1e9)  # clipped to the drive's limits
    v, t = [], 0.0
    while ax.busy and t < 5.0:
        ax.step(0.001)
        t += 0.001
        v.append(ax.velocity)
    assert max(v) == pytest.approx(10.0, rel=1e-6)
    assert t == pytest.approx(1.1, abs=0.01)  # 10 mm at 10 mm/s with 0.1 s ramps at each end
    assert ax.position_steps == 16000 and ax.carriage_mm == pytest.approx(9.9)
    ax.move_to_steps(round(9.95 * 1600), speed_steps_s=1600, accel_steps_s2=16000)
    for _ in range(2000):
        ax.step(0.001)
    assert ax.carriage_mm == pytest.approx(9.9)  # reversal inside the backlash: the carriage stays
    ax.move_to_steps(-5 * 1600, speed_steps_s=16000, accel_steps_s2=160000)
    for _ in range(5000):
        ax.step(0.001)
    assert ax.alarm_code == SimAxis.ALARM_LIMIT and ax.motor_mm == -1.0 and not ax.busy


def test_load_cell_noise_rate_and_seed():
    def samples(seed):
        cfg = sim_config(f"sim.seed={seed}")
        clock = ManualClock()
        world = SimWorld(cfg.sim, steps_per_mm=1600, clock=clock)
        out = []
        for _ in range(400):
            clock.sleep(0.0025)  # 4 reads per sample at 100 Hz
            out.append(world.sensor_n())
        return np.array(out)

    a, b, c = samples(1), samples(1), samples(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.std(a) == pytest.approx(0.0005, rel=0.2)
    assert np.mean(a) == pytest.approx(0.05, abs=3e-4)
    # sample and hold: 100 Hz, so runs of 4 equal reads
    assert len(np.unique(a)) == pytest.approx(100, abs=2)
