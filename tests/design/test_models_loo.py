"""Leave-one-out without refitting every fold: each method's own route against the brute-force refits, the
executor against the serial run, and auto's pick against brute force on a 45-tube campaign."""

import dataclasses
import warnings
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from scipy.optimize import lsq_linear

import design.models.gp as gp_module
from design.models import METHODS, TrainingData, compare_data, cross_validate, fit_method, pick_best
from design.models.data import envelope_from, load_case_from
from design.models.esn import FixedESNModel, PaperESNModel, _bvls_unique
from design.models.validation import refit_predictions
from tests.design.models_fixtures import simulated

EXACT = [m for m in METHODS if m != "elastica-gp"]  # elastica-gp keeps the campaign's hyper-parameters
T_TOL_MM = 1e-9  # the routes differ from the refits by rounding only (seen: 0 to 4e-16 mm)
M_RTOL = 1e-9


def _small():
    """15 tubes (9 on the grid, 6 at random): big enough for every method, small enough to refit quickly."""
    sim = simulated(seed=5, n_grid=9, n_random=6, n_aborted=0)
    data = TrainingData.from_frame(sim.frame)
    return sim, data, envelope_from(data), load_case_from(sim.metadata, data)


def _own_route(method, data, env, lc, seed=0):
    full = fit_method(method, data, envelope=env, load_case=lc, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # clipped answers are part of what is judged
        return type(full).leave_one_out(data, full=full, seed=seed)


def _changed_normalisation(data):
    """The folds whose training set has another largest D or another log-M range than the campaign's."""
    n = len(data)
    full = FixedESNModel._normalisation(data)
    return [i for i in range(n) if FixedESNModel._normalisation(data.subset(np.arange(n) != i)) != full]


def _checked_folds(data):
    """Folds compared with refits: those that change the input normalisation, and the first, middle, last."""
    return sorted({*_changed_normalisation(data), 0, len(data) // 2, len(data) - 1})


def _refits(method, data, env, lc, seed=0, folds=None):
    return refit_predictions(method, data, tuple(range(len(data)) if folds is None else folds), env, lc, seed)


@pytest.mark.parametrize("method", EXACT)
def test_each_methods_own_leave_one_out_equals_the_refits(method):
    _, data, env, lc = _small()
    own = _own_route(method, data, env, lc)
    assert own is not None, f"{method} has no leave-one-out route of its own"
    folds = _checked_folds(data)
    ref = _refits(method, data, env, lc, folds=folds)
    np.testing.assert_allclose(own[0][folds], ref[0], rtol=0, atol=T_TOL_MM)
    np.testing.assert_allclose(own[1][folds], ref[1], rtol=M_RTOL)


def test_the_small_campaign_has_folds_that_change_the_normalisation():
    """So the test above reaches the folds whose features are not rows of the campaign's (esn-fixed) and whose
    inputs are scaled anew (paper-esn)."""
    _, data, _, _ = _small()
    assert 0 < len(_changed_normalisation(data)) < len(data) - 3


def test_the_warm_bounded_least_squares_finds_the_cold_optimum():
    """paper-esn's folds start BVLS from the campaign's solution; they must land on the cold solve's optimum
    (and not merely fall back to the cold solve every time)."""
    _, data, env, lc = _small()
    full = fit_method("paper-esn", data, envelope=env, load_case=lc)
    n = len(data)
    for i in (0, n // 2, n - 1):
        zmat, b, upper, _ = PaperESNModel._design(data.subset(np.arange(n) != i), envelope=env, seed=0)
        warm = _bvls_unique(zmat, b, upper, start=full.w_out)
        assert warm is not None
        cold = lsq_linear(zmat, b, bounds=(0.0, upper), method="bvls").x
        np.testing.assert_allclose(warm, np.clip(cold, 0.0, upper), rtol=0, atol=1e-12 * upper)
    # a degenerate problem (two equal columns, both free): no unique optimum, so no warm answer
    a = np.array([[1.0, 1.0], [1.0, 1.0], [0.0, 0.0]])
    assert _bvls_unique(a, np.array([0.5, 0.5, 0.0]), 1.0, start=np.array([0.2, 0.3])) is None


def test_elastica_gp_leave_one_out_is_the_refit_with_the_campaigns_hyper_parameters(monkeypatch):
    """(How far that is from re-maximising the likelihood per fold: the 45-tube test at the end.)"""
    _, data, env, lc = _small()
    full = fit_method("elastica-gp", data, envelope=env, load_case=lc)
    own = _own_route("elastica-gp", data, env, lc)

    def fixed_hyper_parameters(x, y, w, *, seed=0):  # a refit that does not re-maximise the likelihood
        return {"length": full.length, "signal_var": full.signal_var, "noise_var": full.noise_var,
                "alpha": gp_module.posterior_weights(x, y, w, full.length, full.signal_var, full.noise_var)}

    monkeypatch.setattr(gp_module, "fit_gp", fixed_hyper_parameters)
    folds = _checked_folds(data)
    fixed = _refits("elastica-gp", data, env, lc, folds=folds)
    np.testing.assert_allclose(own[0][folds], fixed[0], rtol=0, atol=T_TOL_MM)
    np.testing.assert_allclose(own[1][folds], fixed[1], rtol=M_RTOL)


def _figures(r):
    """Everything but the timings (measured, so never equal)."""
    out = {k: v for k, v in r.summary().items() if k not in ("train_time_s", "query_time_ms")}
    return out, r.loo_thickness_mm, r.loo_metric_per_mm


def _assert_same(a, b):
    fa, fb = _figures(a), _figures(b)
    assert fa[0] == fb[0]
    np.testing.assert_array_equal(fa[1], fb[1])
    np.testing.assert_array_equal(fa[2], fb[2])


def test_a_process_pool_gives_the_serial_figures():
    sim, data, env, lc = _small()
    kw = dict(envelope=env, load_case=lc, seed=2, oracle=sim.oracle, holdout_n=50)
    methods = ["elastica", "euler-bernoulli", "elastica-gp"]  # the GP's folds share elastica's moduli here
    seen = []
    serial = compare_data(data, methods=methods, **kw)
    with ProcessPoolExecutor(2) as pool:
        parallel = compare_data(data, methods=methods, progress=seen.append, executor=pool, **kw)
        # refitted folds as jobs: 15 folds in 15 jobs, gathered in order
        refit_pool = cross_validate(data, "euler-bernoulli", loo="refit", executor=pool, **kw)
    assert seen == methods
    assert [r.method for r in parallel] == methods
    for a, b in zip(serial, parallel):
        _assert_same(a, b)
    refit_serial = cross_validate(data, "euler-bernoulli", loo="refit", **kw)
    assert refit_serial.loo == refit_pool.loo == "refit" and serial[1].loo == "fast"
    _assert_same(refit_serial, refit_pool)
    _assert_same(refit_serial, dataclasses.replace(serial[1], loo="refit"))


def test_an_unknown_loo_is_refused():
    _, data, env, lc = _small()
    with pytest.raises(ValueError, match="loo must be one of fast, refit"):
        cross_validate(data, "elastica", envelope=env, load_case=lc, loo="closed")


@pytest.mark.slow
def test_auto_picks_what_brute_force_picks_on_45_tubes():
    """Every method but elastica-gp gives the refits' figures (tests above), so brute force differs only in
    the GP's: refit its folds (in a pool, the slow part) and pick from both sets of figures."""
    sim = simulated(seed=0)
    data = TrainingData.from_frame(sim.frame)
    kw = dict(envelope=envelope_from(data), load_case=load_case_from(sim.metadata, data), oracle=sim.oracle)
    with ProcessPoolExecutor(2) as pool:
        fast = compare_data(data, executor=pool, **kw)
        gp_refit = cross_validate(data, "elastica-gp", loo="refit", executor=pool, **kw)
    brute = [gp_refit if r.method == "elastica-gp" else r for r in fast]
    assert pick_best(fast).method == pick_best(brute).method == "elastica"
    gp_fast = next(r for r in fast if r.method == "elastica-gp")
    assert gp_fast.loo == "fast" and gp_refit.loo == "refit"
    # the definition moved (hyper-parameters fixed), but not far
    dt = np.abs(gp_fast.loo_thickness_mm - gp_refit.loo_thickness_mm).max()
    assert 1e-6 < dt < 0.2  # mm; seen: 0.088
    assert abs(gp_fast.score_pct - gp_refit.score_pct) < 0.05  # %-points; seen: 0.0016
    np.testing.assert_allclose(gp_fast.loo_metric_per_mm, gp_refit.loo_metric_per_mm, rtol=0.02)


def test_the_fold_moduli_are_the_refits_to_the_bit():
    """All folds' bounded searches run in lock-step; each must take scipy's steps on its own."""
    from design.models.physics import fit_elastica_modulus_mpa, loo_moduli_mpa

    _, data, _, _ = _small()
    n = len(data)
    np.testing.assert_array_equal(loo_moduli_mpa(data), [fit_elastica_modulus_mpa(data.subset(np.arange(n) != i))
                                                          for i in range(n)])
