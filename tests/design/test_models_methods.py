import warnings

import numpy as np
import pytest

import mechanics
from design.models import (METHODS, ExtrapolationWarning, TrainingData, creep_modulus_mpa, cross_validate, fit_method,
                           oracle_from_campaign, train)
from design.models.data import envelope_from, load_case_from
from tests.design.models_fixtures import csv_campaign, sim_campaign, simulated  # noqa: F401  (fixtures)


def _fit(frame, metadata, method, seed=0):
    return train(frame, metadata, method=method, seed=seed, cross_validated=False)


def _check_inside(model, d, m):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExtrapolationWarning)
        t = model.thickness_mm(d, m)
    lo, hi = model.thickness_bounds_mm(np.broadcast_to(d, t.shape))
    assert t.shape == np.broadcast(d, m).shape
    assert np.all(np.isfinite(t))
    assert np.all(t >= lo - 1e-12) and np.all(t <= hi + 1e-12)
    return t


@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("source", ["simulated", "csv"])
def test_every_method_trains_and_stays_printable(method, source, sim_campaign, csv_campaign):
    if source == "simulated":
        frame, meta = sim_campaign.frame, sim_campaign.metadata
    else:
        frame, meta = csv_campaign[0].frame, csv_campaign[0].metadata
    model = _fit(frame, meta, method)
    assert model.method == method
    rng = np.random.default_rng(5)
    # in range, small batch (exact path) and large batch (tabulated path)
    for n in (7, 400):
        d = rng.uniform(6, 14, n)
        m = np.exp(rng.uniform(np.log(7e-4), np.log(1.3e-2), n))
        _check_inside(model, d, m)
    # far outside: diameters and metrics the campaign never saw, with a warning
    d = np.array([2.5, 3.0, 20.0, 30.0, 10.0, 10.0])
    m = np.array([1e-2, 1e-5, 1e-3, 0.5, 1e-6, 0.2])
    with pytest.warns(ExtrapolationWarning):
        model.thickness_mm(d, m)
    _check_inside(model, d, m)
    _check_inside(model, np.linspace(2.5, 30, 300), 0.004)
    assert np.ndim(_check_inside(model, 10.0, 0.003)) == 0


def test_only_ok_rows_are_trained_on(sim_campaign):
    assert (sim_campaign.frame["status"] != "ok").sum() == 2
    model = _fit(sim_campaign.frame, sim_campaign.metadata, "elastica")
    assert model.provenance["n_samples"] == 45
    assert model.provenance["excluded_samples"] == 2
    assert not any(s.startswith("X") for s in model.provenance["campaign"]["sample_ids"])


def test_campaign_metric_is_phi_over_measured_arc_length(csv_campaign):
    camp, sim = csv_campaign
    data = TrainingData.from_frame(camp.frame)
    np.testing.assert_allclose(data.metric_per_mm, data.phi_rad / data.arc_length_mm)
    assert camp.metadata["force_target_n"] == pytest.approx(0.373, abs=0.002)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_elastica_recovers_the_simulated_modulus(seed):
    sim = simulated(seed=seed)
    model = _fit(sim.frame, sim.metadata, "elastica")
    e_true = creep_modulus_mpa(instant_modulus_mpa=15, relaxed_modulus_mpa=10, tau_s=4, time_s=3)
    assert model.modulus_mpa == pytest.approx(e_true, rel=0.03)
    e = model.effective_modulus_mpa([7.0, 10.0, 13.0], [1.5, 2.5, 5.0])
    np.testing.assert_allclose(e, model.modulus_mpa, rtol=1e-6)
    if seed == 0:  # the GP's correction is tiny on the simulator's own physics: same modulus within 1 %
        gp = _fit(sim.frame, sim.metadata, "elastica-gp")
        np.testing.assert_allclose(gp.effective_modulus_mpa([7.0, 10.0, 13.0], [1.5, 2.5, 5.0]), e_true, rtol=0.03)


def test_elastica_achieved_metric_within_twice_the_noise_floor(sim_campaign):
    data = TrainingData.from_frame(sim_campaign.frame)
    oracle = oracle_from_campaign(sim_campaign.frame, sim_campaign.metadata)
    assert oracle.modulus_mpa == pytest.approx(sim_campaign.oracle.modulus_mpa)
    r = cross_validate(data, "elastica", envelope=envelope_from(data),
                       load_case=load_case_from(sim_campaign.metadata, data), oracle=oracle)
    assert 1.0 < r.noise_floor_pct < 6.0
    assert r.loo_achieved_rms_pct < 2 * r.noise_floor_pct
    assert r.holdout_achieved_rms_pct < 1.0  # against the true material, asked M exact
    assert r.query_time_ms > 0 and r.train_time_s > 0


def test_euler_bernoulli_is_far_off_at_these_rotations(sim_campaign):
    oracle = sim_campaign.oracle
    rng = np.random.default_rng(2)
    d = rng.uniform(6, 14, 200)
    for method, worst in (("elastica", 1.0), ("euler-bernoulli", 20.0)):
        model = _fit(sim_campaign.frame, sim_campaign.metadata, method)
        lo, hi = model.thickness_bounds_mm(d)
        t = lo + (hi - lo) * rng.uniform(0, 1, d.size)
        asked = oracle.metric_per_mm(d, t)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ExtrapolationWarning)
            got = oracle.metric_per_mm(d, model.thickness_mm(d, asked))
        err = 100 * np.sqrt(np.mean((got / asked - 1) ** 2))
        assert (err < worst) if method == "elastica" else (err > worst)


@pytest.mark.parametrize("method", ["elastica", "elastica-gp", "esn-fixed"])
def test_forward_and_inverse_agree(method, sim_campaign):
    model = _fit(sim_campaign.frame, sim_campaign.metadata, method)
    rng = np.random.default_rng(9)
    d = rng.uniform(6.5, 13.5, 300)
    lo, hi = model.thickness_bounds_mm(d)
    t = lo + (hi - lo) * rng.uniform(0.1, 0.9, d.size)
    m = model.metric_per_mm(d, t)
    for batch in (slice(0, 5), slice(None)):  # exact and tabulated inverse
        back = model.thickness_mm(d[batch], m[batch])
        # compare in M: near the solid limit t is barely identifiable, M is what must be reproduced
        np.testing.assert_allclose(model.metric_per_mm(d[batch], back), m[batch], rtol=2e-3)


def test_gp_learns_a_departure_from_one_modulus():
    """A material whose effective modulus rises 20 % across the tested diameters: the GP corrects for it."""
    sim = simulated(seed=4, n_aborted=0)
    frame = sim.frame.copy()

    def true_metric(d, t, f=0.373):
        e = sim.oracle.modulus_mpa * (1 + 0.2 * (np.asarray(d) - 10) / 8)
        alpha = f * 90.0**2 / (e * mechanics.second_moment_mm4(d, t))
        return mechanics.tip_angle_for_alpha(alpha) / 90.0

    rng = np.random.default_rng(4)
    phi = true_metric(frame["diameter_mm"], frame["thickness_mm"], frame["force_n"]) * 90.0
    frame["phi_rad"] = phi + rng.normal(0, np.deg2rad(0.2), len(frame))
    frame["metric_per_mm"] = frame["phi_rad"] / frame["arc_length_mm"]
    d = rng.uniform(6, 14, 200)
    errs = {}
    for method in ("elastica", "elastica-gp"):
        model = _fit(frame, sim.metadata, method)
        lo, hi = model.thickness_bounds_mm(d)
        t = lo + (hi - lo) * rng.uniform(0, 1, d.size)
        asked = true_metric(d, t)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ExtrapolationWarning)
            got = true_metric(d, model.thickness_mm(d, asked))
        errs[method] = np.sqrt(np.mean((got / asked - 1) ** 2))
    assert errs["elastica-gp"] < 0.5 * errs["elastica"]


def test_paper_esn_is_reproducible_and_clusters(sim_campaign):
    a = _fit(sim_campaign.frame, sim_campaign.metadata, "paper-esn", seed=3)
    b = _fit(sim_campaign.frame, sim_campaign.metadata, "paper-esn", seed=3)
    c = _fit(sim_campaign.frame, sim_campaign.metadata, "paper-esn", seed=4)
    np.testing.assert_array_equal(a.w_out, b.w_out)
    data = TrainingData.from_frame(sim_campaign.frame)
    with pytest.warns(ExtrapolationWarning):  # the 6 mm tubes: the ESN answers walls thicker than they allow
        ta = a.thickness_mm(data.diameter_mm, data.metric_per_mm)
    ta_b = _check_inside(b, data.diameter_mm, data.metric_per_mm)
    np.testing.assert_array_equal(ta, ta_b)
    assert not np.array_equal(ta, _check_inside(c, data.diameter_mm, data.metric_per_mm))
    upper = (a.envelope.t_max_mm - a.envelope.t_min_mm) / (a.w_out.size)
    assert np.all(a.w_out >= 0) and np.all(a.w_out <= upper * (1 + 1e-9))  # Eq. 12's bound holds
    # the literal bound caps the output near r * mean(z): the predictions cluster in a narrow band
    assert np.std(ta) < 0.5 * np.std(data.thickness_mm)


def test_auto_picks_by_cross_validation(sim_campaign):
    model = train(sim_campaign.frame, sim_campaign.metadata, method="auto",
                  candidates=("elastica", "euler-bernoulli"))
    assert model.method == "elastica"
    assert model.cv["selected_by"] == "auto"
    names = [c["method"] for c in model.cv["candidates"]]
    assert names == ["elastica", "euler-bernoulli"]
    assert model.cv["loo_achieved_rms_pct"] == min(c["loo_achieved_rms_pct"] for c in model.cv["candidates"])


def test_bounds_and_bad_input(sim_campaign):
    model = fit_method("elastica", TrainingData.from_frame(sim_campaign.frame),
                       envelope=envelope_from(TrainingData.from_frame(sim_campaign.frame), min_bore_mm=1.0),
                       load_case=load_case_from(sim_campaign.metadata, TrainingData.from_frame(sim_campaign.frame)))
    lo, hi = model.thickness_bounds_mm([2.0, 6.0, 14.0, 40.0])
    np.testing.assert_allclose(hi, [0.5, 2.5, 6.0, 6.0])
    np.testing.assert_allclose(lo, [0.5, 1.0, 1.0, 1.0])  # D = 2 mm: the range is empty, lo = hi
    with pytest.raises(ValueError, match="no wall"):
        model.thickness_bounds_mm(0.8)
    with pytest.raises(ValueError, match="metric_per_mm"):
        model.thickness_mm(10.0, -0.001)
    with pytest.raises(ValueError, match="diameter"):
        model.thickness_mm(np.nan, 0.003)
    with pytest.raises(ValueError, match="radius"):
        model.metric_per_mm(10.0, 6.0)


def test_training_refuses_a_table_without_usable_rows(sim_campaign):
    frame = sim_campaign.frame.copy()
    frame["status"] = "aborted"
    with pytest.raises(ValueError, match="at least 3"):
        train(frame, sim_campaign.metadata, method="elastica")
    with pytest.raises(ValueError, match="phi_rad"):
        train(sim_campaign.frame.drop(columns=["phi_rad"]), sim_campaign.metadata, method="elastica")
    with pytest.raises(ValueError, match="unknown method"):
        train(sim_campaign.frame, sim_campaign.metadata, method="magic")


def test_tabulated_and_exact_inverse_agree_on_clipping(sim_campaign):
    """Large batches go through the (D, log M) table; small ones are solved exactly: same answers."""
    model = _fit(sim_campaign.frame, sim_campaign.metadata, "elastica-gp")
    rng = np.random.default_rng(12)
    d = rng.uniform(6, 14, 300)
    m = np.exp(rng.uniform(np.log(6e-4), np.log(1.4e-2), 300))  # many unreachable at their D
    with warnings.catch_warnings(record=True) as big_w:
        warnings.simplefilter("always")
        big = model.thickness_mm(d, m)
    small = np.concatenate([_check_inside(model, d[i:i + 5], m[i:i + 5]) for i in range(0, 300, 5)])
    lo, hi = model.thickness_bounds_mm(d)
    at_bound = np.isclose(small, lo) | np.isclose(small, hi)
    assert at_bound.sum() > 50 and any("nearest bound" in str(w.message) for w in big_w)
    np.testing.assert_allclose(big[at_bound], small[at_bound], atol=1e-6)
    free = ~at_bound
    np.testing.assert_allclose(model.metric_per_mm(d[free], big[free]), m[free], rtol=1e-3)
