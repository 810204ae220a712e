import numpy as np
import pytest
from scipy.integrate import solve_ivp

import mechanics as m


def _reference_shooting(alpha):
    """Shoot theta'' = -alpha cos(theta) from the clamp for theta'(1) = 0 (independent of the closed form)."""
    from scipy.optimize import brentq

    def tip_moment(k0):
        sol = solve_ivp(lambda s, z: [z[1], -alpha * np.cos(z[0])], (0, 1), [0.0, k0], rtol=1e-12, atol=1e-12)
        return sol.y[1, -1]

    k0 = brentq(tip_moment, 1e-9, alpha * 1.0001)
    sol = solve_ivp(lambda s, z: [np.cos(z[2]), np.sin(z[2]), z[3], -alpha * np.cos(z[2])], (0, 1),
                    [0, 0, 0, k0], rtol=1e-12, atol=1e-12)
    x, y, th, _ = sol.y[:, -1]
    return th, y, x


@pytest.mark.parametrize("alpha", [0.05, 0.5, 2.0, 5.0, 9.0])
def test_closed_form_matches_shooting(alpha):
    phi, y, x = m.tip_state_for_alpha(alpha)
    phi_r, y_r, x_r = _reference_shooting(alpha)
    assert phi == pytest.approx(phi_r, abs=1e-8)
    assert y == pytest.approx(y_r, abs=1e-8)
    assert x == pytest.approx(x_r, abs=1e-8)


def test_small_load_is_euler_bernoulli_with_squared_length():
    ei, length, force = 5000.0, 90.0, 1e-3
    phi = m.tip_angle_for_alpha(force * length**2 / ei)
    assert phi == pytest.approx(m.euler_bernoulli_tip_angle(force, length_mm=length, ei_nmm2=ei), rel=1e-5)
    d = m.deflection_for_force(force, length_mm=length, ei_nmm2=ei)
    assert d == pytest.approx(m.euler_bernoulli_deflection(force, length_mm=length, ei_nmm2=ei), rel=1e-5)


def test_euler_bernoulli_is_far_off_at_large_rotation():
    ei = 10.0 * m.second_moment_mm4(6, 1)
    eb = m.euler_bernoulli_tip_angle(0.373, length_mm=90, ei_nmm2=ei)
    true = m.tip_angle_for_alpha(0.373 * 90**2 / ei)
    assert eb / true > 1.3  # tens of percent


def test_inversions_round_trip_vectorized():
    alpha = np.geomspace(1e-6, 12, 200)
    phi = m.tip_angle_for_alpha(alpha)
    np.testing.assert_allclose(m.alpha_for_tip_angle(phi), alpha, rtol=1e-9)
    ei = 3000.0
    f = alpha * ei / 80**2
    d = m.deflection_for_force(f, length_mm=80, ei_nmm2=ei)
    back = m.force_for_deflection(d, length_mm=80, ei_nmm2=ei)
    big = alpha > 1e-4  # below, y ~ alpha/3 is computed from a difference of elliptic integrals: ~1e-6 relative
    np.testing.assert_allclose(back[big], f[big], rtol=1e-8)
    np.testing.assert_allclose(back, f, rtol=1e-5)
    assert m.force_for_deflection(-1.0, length_mm=80, ei_nmm2=ei) == 0.0


def test_shape_is_inextensible_and_consistent():
    sh = m.shape_for_force(0.373, length_mm=90, ei_nmm2=10 * m.second_moment_mm4(6, 1), n_points=4001)
    seg = np.hypot(np.diff(sh.x_mm), np.diff(sh.y_mm)).sum()
    assert seg == pytest.approx(90.0, rel=1e-6)
    phi, y, x = m.tip_state_for_alpha(0.373 * 90**2 / (10 * m.second_moment_mm4(6, 1)))
    assert sh.tip_angle_rad == pytest.approx(phi, abs=1e-9)
    assert sh.deflection_mm == pytest.approx(90 * y, abs=1e-7)
    assert sh.metric_per_mm == pytest.approx(phi / 90)


def test_beyond_vertical_is_refused():
    with pytest.raises(ValueError, match="past"):
        m.tip_state_for_alpha(1e4)
    with pytest.raises(ValueError, match="beyond"):
        m.force_for_deflection(89.0, length_mm=90, ei_nmm2=100.0)


def test_varying_section_reduces_to_uniform():
    ei = 12 * m.second_moment_mm4(8, 1.5)
    v = m.shape_varying_section((np.array([0, 90.0]), np.array([ei, ei])), length_mm=90, force_n=0.373)
    u = m.shape_for_force(0.373, length_mm=90, ei_nmm2=ei)
    np.testing.assert_allclose(v.y_mm, u.y_mm, atol=1e-6)
    np.testing.assert_allclose(v.theta_rad, u.theta_rad, atol=1e-8)


def test_varying_section_against_finite_difference_reference():
    """A stepped tube: solve the BVP independently with scipy's collocation solver."""
    from scipy.integrate import solve_bvp

    length, force = 90.0, 0.373

    def ei(s):
        return 12 * m.second_moment_mm4(8, 1.0 + 2.0 * np.asarray(s) / length)

    v = m.shape_varying_section(ei, length_mm=length, force_n=force, n_points=91)

    def rhs(s, z):  # z = x, y, theta, m(moment)
        return np.vstack([np.cos(z[2]), np.sin(z[2]), z[3] / ei(s), -force * np.cos(z[2])])

    def bc(za, zb):
        return np.array([za[0], za[1], za[2], zb[3]])

    s = np.linspace(0, length, 200)
    guess = np.vstack([s, 0 * s, 0 * s, force * (length - s)])
    ref = solve_bvp(rhs, bc, s, guess, tol=1e-8, max_nodes=100000)
    assert ref.success
    np.testing.assert_allclose(v.y_mm, ref.sol(v.s_mm)[1], atol=1e-5)
    np.testing.assert_allclose(v.theta_rad, ref.sol(v.s_mm)[2], atol=1e-7)


def test_section_and_inverse():
    i = m.second_moment_mm4(10, 2)
    assert i == pytest.approx(np.pi / 64 * (10**4 - 6**4))
    assert m.thickness_for_second_moment(10, i) == pytest.approx(2.0)
    assert np.isnan(m.thickness_for_second_moment(10, 2 * m.second_moment_mm4(10, 5)))
    with pytest.raises(ValueError, match="radius"):
        m.second_moment_mm4(6, 4)


def test_qlv_limits_and_creep_between_moduli():
    prony = m.Prony.single(instant_modulus_mpa=15, relaxed_modulus_mpa=10, tau_s=4)
    assert prony.instant_modulus_mpa == 15
    q = m.QLVForce(prony)
    assert q.step(0.0, 0.02) == pytest.approx(0.3)
    for _ in range(2000):
        f = q.step(0.05, 0.02)
    assert f == pytest.approx(0.2, rel=1e-6)
    # step size independence of the exact recursion for a linear ramp
    a, b = m.QLVForce(prony), m.QLVForce(prony)
    for k in range(1, 101):
        a.step(0.01, 0.001 * k)
    for k in range(1, 11):
        b.step(0.1, 0.01 * k)
    assert a.force_n == pytest.approx(b.force_n, rel=1e-3)


def test_tube_free_part():
    t = m.Tube.uniform(10, 2, 100)
    f = t.free_part(10)
    assert f.length_mm == 90 and f.is_uniform
    assert f.second_moment_at(45) == pytest.approx(m.second_moment_mm4(10, 2))
    with pytest.raises(ValueError):
        m.Tube(100, np.array([0, 50.0]), np.ones(2), np.ones(2))


@pytest.mark.parametrize("tip_deg", [5.0, 30.0, 55.0, 75.0])
def test_whole_shape_matches_the_ode_at_every_sample(tip_deg):
    """Every sample, not just the tip: scipy 1.17's ellipeinc is wrong at some arguments (a 30 degree tip sampled
    at 801 points hit one; see tests/mechanics/repro_scipy_ellipeinc.py and the test below)."""
    alpha = float(m.alpha_for_tip_angle(np.deg2rad(tip_deg)))
    sh = m.shape_for_force(alpha, length_mm=1.0, ei_nmm2=1.0, n_points=801)
    sol = solve_ivp(lambda s, z: [np.cos(z[2]), np.sin(z[2]), z[3], -alpha * np.cos(z[2])], (0, 1),
                    [0, 0, 0, np.sqrt(2 * alpha * np.sin(np.deg2rad(tip_deg)))], rtol=1e-11, atol=1e-12,
                    t_eval=sh.s_mm, method="DOP853")
    np.testing.assert_allclose(sh.x_mm, sol.y[0], atol=1e-8)
    np.testing.assert_allclose(sh.y_mm, sol.y[1], atol=1e-8)
    np.testing.assert_allclose(sh.theta_rad, sol.y[2], atol=1e-8)


def test_carlson_forms_are_right_where_scipys_ellipeinc_jumps():
    """The reproducer, in a clean process, shows scipy's jump (while scipy 1.17 is installed); ours is the integral."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from mechanics.elastica import ellipeinc

    script = Path(__file__).with_name("repro_scipy_ellipeinc.py")
    out = json.loads(subprocess.run([sys.executable, "-I", str(script)], capture_output=True, text=True,
                                    check=True).stdout)
    assert out["integral"] == pytest.approx(1.0449912287, abs=1e-9)
    assert float(ellipeinc(out["psi"], out["m"])) == pytest.approx(out["integral"], abs=1e-13)
    if out["scipy"].startswith("1.17."):  # the claim in mechanics.elastica stays true for the scipy we run on
        assert out["scipy_ellipeinc"] == pytest.approx(1.1206822304, abs=1e-9)
