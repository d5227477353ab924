"""Identification for simulation: output-error sensitivities, focus, the guard, reports."""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.data import Dataset, write_csv
from ebs_surrogate.errors import ConvergenceWarning
from ebs_surrogate.identification import simfocus, simwindows
from ebs_surrogate.identification.evaluation import evaluate_model, format_fit
from ebs_surrogate.identification.identify import TrainingSettings, train_model
from ebs_surrogate.identification.modelfile import save_model
from ebs_surrogate.identification.regressors import (
    continue_free_run,
    default_mfs,
    make_structure,
    parse_term,
)
from ebs_surrogate.runtime import canfis
from ebs_surrogate.runtime.narx import FreeRun, NarxModel, NarxStructure, Term, simulate_guarded


def _narx_data(seed: int, n: int, noise: float, amp: float = 1.0) -> Dataset:
    """y(k) = 0.8 y(k-1) + 0.5 tanh(3 u(k-1)) - 0.1 y(k-1)^2 u(k-1), plus output noise."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-amp, amp, n // 20 + 1), 20)[:n]
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.8 * y[k - 1] + 0.5 * np.tanh(3 * u[k - 1]) - 0.1 * y[k - 1] ** 2 * u[k - 1]
    y_meas = y + noise * rng.normal(size=n)
    t = np.arange(n) * 0.01
    return Dataset(t, {"u": u, "y": y_meas}, {"u": "V", "y": "m"}, name=f"narx{seed}.csv")


@pytest.mark.slow
def test_output_error_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    n = 300
    u = rng.uniform(-1, 1, (n, 1))
    y = np.zeros((n, 2))
    for k in range(2, n):
        y[k, 0] = 0.6 * y[k - 1, 0] - 0.1 * y[k - 2, 0] + np.tanh(u[k - 1, 0]) + 0.1 * y[k - 1, 1]
        y[k, 1] = 0.5 * y[k - 1, 1] + 0.3 * u[k - 1, 0] ** 2
    # Terms: u(k-1); a combined y1(k-1) - 0.5 y1(k-2); y2(k-1).
    terms = (((False, 0, 1, 1.0),), ((True, 0, 1, 1.0), (True, 0, 2, -0.5)),
             ((True, 1, 1, 1.0),))
    X = np.column_stack([u[1:-1, 0], y[1:-1, 0] - 0.5 * y[:-2, 0], y[1:-1, 1]])
    lo, span = X.min(0), np.ptp(X, 0)
    prob = simfocus.SimulationProblem(
        terms=terms, records=((u, y),), guard_x=(lo - 10 * span, lo + 11 * span),
        guard_y=(y.min(0) - 10, y.max(0) + 10), window=120, x_lo=lo, x_span=span)
    mdl = simwindows.WindowModel((2, 2, 1), 2)
    phi = rng.normal(0, 0.3, mdl.P)
    phi[: mdl.n_prem // 2] = rng.uniform(0, 1, mdl.n_prem // 2)
    phi[mdl.n_prem // 2 : mdl.n_prem] = np.log(0.5)
    win = simwindows.Windows(prob.records, 2, 120)
    sigma = np.array([1.0, 2.0])

    def residual_and_jacobian(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows: list[np.ndarray] = []
        simwindows.run_windows(prob, mdl, p, win, sigma, True, None, rows)
        a = np.vstack(rows)
        return a[:, 0], a[:, 1:]

    _, jac = residual_and_jacobian(phi)
    # Window blocks (one window each here) accumulate the same normal equations.
    _, jtj, jte, _ = simwindows.run_windows(prob, mdl, phi, win, sigma, True)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(simwindows, "BLOCK_BYTES", 1)
        _, jtj1, jte1, _ = simwindows.run_windows(prob, mdl, phi, win, sigma, True)
    assert win.W == 3
    np.testing.assert_allclose(jtj1, jtj, rtol=1e-12, atol=1e-12 * np.abs(jtj).max())
    np.testing.assert_allclose(jte1, jte, rtol=1e-12, atol=1e-12 * np.abs(jte).max())
    np.testing.assert_allclose(jtj, jac.T @ jac, rtol=1e-10, atol=1e-10 * np.abs(jtj).max())
    fd = np.empty_like(jac)
    h = 1e-6
    for i in range(mdl.P):
        up, dn = phi.copy(), phi.copy()
        up[i] += h
        dn[i] -= h
        fd[:, i] = -(residual_and_jacobian(up)[0] - residual_and_jacobian(dn)[0]) / (2 * h)
    assert np.abs(jac).max() > 0.1
    np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-7)


@pytest.fixture(scope="module")
def narx_fits():
    train, test = _narx_data(1, 4000, 0.05), _narx_data(2, 2000, 0.0)
    st = make_structure(["u"], ["y"], [1], [1])
    out = {}
    for focus in ("prediction", "simulation"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model, res = train_model([train], st, TrainingSettings(n_mfs=(2, 2), focus=focus),
                                     name=focus)
        out[focus] = (model, res, evaluate_model(model, test))
    return out


def test_simulation_focus_beats_prediction_focus_in_free_run(narx_fits):
    fit = {f: rep["outputs"]["y"]["fit_percent"] for f, (_, _, rep) in narx_fits.items()}
    assert fit["simulation"] > fit["prediction"], fit
    model, res, rep = narx_fits["simulation"]
    assert res.focus == "simulation" and len(res.sim_cost_history) > 1
    assert res.sim_cost_history[-1] < res.sim_cost_history[0]
    # And both beat the linear ARX of the same regressors on this nonlinear system.
    assert rep["outputs"]["y"]["fit_percent"] > rep["arx"]["outputs"]["y"]["fit_percent"]
    assert rep["verdicts"] == []


def test_default_shrinkage_is_nonzero_and_recorded(narx_fits):
    model, res, _ = narx_fits["simulation"]
    assert res.ridge > 0
    assert model.provenance["fit"]["ridge"] == res.ridge
    assert model.arx is not None and model.arx.n_rules == 1


def _unstable_model(margin: float = 0.5, state_margin: float = 0.0) -> NarxModel:
    """y(k) = 1.5 y(k-1) + u(k-1): every free run leaving 0 grows without bound."""
    st = NarxStructure(("u",), ("y",), (Term("u", 1), Term("y", 1)))
    cons = np.array([[[1.0], [1.5], [0.0]]])  # one rule: p_u, p_y, r
    params = canfis.CanfisParams((1, 1), (np.array([0.0]), np.array([0.0])),
                                 (np.array([0.0]), np.array([0.0])), cons)
    return NarxModel("unstable", st, params, 0.01, np.array([-1.0, -2.0]),
                     np.array([1.0, 2.0]), np.array([0.0]), output_lower=np.array([-2.0]),
                     output_upper=np.array([2.0]), guard_margin=margin,
                     state_margin=state_margin, arx=params)  # its own ARX: one linear rule


def test_guard_keeps_an_unstable_model_finite_and_counts_its_actions():
    model = _unstable_model()
    U = np.ones((2000, 1))
    Y, flags, guarded = simulate_guarded(model, U, y0=[0.0])
    assert np.all(np.isfinite(Y))
    # Output bound: training range [-2, 2] widened by 0.5 spans -> [-4, 4].
    assert Y.max() == pytest.approx(4.0)
    assert guarded.sum() > 1900 and flags[guarded].all()
    run = FreeRun(model)
    for _ in range(100):
        run.step([1.0])
    assert run.guard_count == int(guarded[1:101].sum())
    run.reset()
    assert run.guard_count == 0
    # Without the guard (margins infinite are not allowed; huge ones) the run overflows.
    with np.errstate(over="ignore", invalid="ignore"):
        Y_free, _, _ = simulate_guarded(_unstable_model(1e300, 1e300), U, y0=[0.0])
    assert not np.all(np.isfinite(Y_free[-1])) or np.abs(Y_free[-1]).max() > 1e100


def test_continued_free_run_equals_the_run_from_the_start():
    # Lags 1 and 2 of an input and an output, two MFs on y(k-1): the rebuilt history must hold
    # the right inputs and outputs in the right slots, also right after the start.
    rng = np.random.default_rng(3)
    st = NarxStructure(("u",), ("y",), (Term("u", 1), Term("u", 2), Term("y", 1), Term("y", 2)))
    cons = rng.normal(0.0, 0.2, (2, 5, 1))
    cons[:, 2, 0] = [0.7, 0.5]
    params = canfis.CanfisParams(
        (1, 1, 2, 1), (np.zeros(1), np.zeros(1), np.array([-1.0, 1.0]), np.zeros(1)),
        (np.zeros(1), np.zeros(1), np.zeros(2), np.zeros(1)), cons)
    model = NarxModel("lags", st, params, 0.01, -np.ones(4), np.ones(4), np.array([0.3]),
                      output_lower=np.array([-1.0]), output_upper=np.array([1.0]))
    U = rng.uniform(-1.0, 1.0, (300, 1))
    Y, _, guarded = simulate_guarded(model, U, y0=[0.3])
    assert guarded.any() and not guarded.all()  # the guard acts somewhere, not everywhere
    for k0 in (1, 2, 3, 4, 150, 299, 300):
        np.testing.assert_array_equal(continue_free_run(model, U, Y[:k0]), Y)


def test_guard_hands_a_state_outside_its_bounds_to_the_arx():
    # The unstable CANFIS pushes y past its training range [-2, 2] (state margin 0); the sample
    # after, y comes from the ARX y = 0.5 u + 0.5 y at the bounded state: 0.5 + 0.5 * 2 = 1.5,
    # and the run does not latch at the output bound as it does without an ARX.
    arx = canfis.CanfisParams((1, 1), (np.zeros(1), np.zeros(1)), (np.zeros(1), np.zeros(1)),
                              np.array([[[0.5], [0.5], [0.0]]]))
    model = dataclasses.replace(_unstable_model(), arx=arx)
    U = np.ones((400, 1))
    Y, _, guarded = simulate_guarded(model, U, y0=[0.0])
    k = int(np.argmax(Y[:, 0] > 2.0))  # first output beyond the state bound
    assert k > 0 and guarded[k + 1] and not guarded[1:k].any()
    assert Y[k + 1, 0] == pytest.approx(1.5)
    assert Y.max() < 4.0  # never held at the output bound
    latched, _, _ = simulate_guarded(_unstable_model(), U, y0=[0.0])
    assert latched[-1, 0] == pytest.approx(4.0)


def test_simulation_focus_free_run_hands_over_to_the_arx_like_freerun():
    # The training's windowed free run applies the same hand-over as FreeRun.
    arx = canfis.CanfisParams((1, 1), (np.zeros(1), np.zeros(1)), (np.zeros(1), np.zeros(1)),
                              np.array([[[0.5], [0.5], [0.0]]]))
    model = dataclasses.replace(_unstable_model(), arx=arx)
    U = np.ones((300, 1))
    Y_ref, _, _ = simulate_guarded(model, U, y0=[0.0])
    xlo, xhi, ylo, yhi = model.guard_bounds()
    prob = simfocus.SimulationProblem(
        terms=(((False, 0, 1, 1.0),), ((True, 0, 1, 1.0),)), records=((U, Y_ref),),
        guard_x=(xlo, xhi), guard_y=(ylo, yhi), window=400,
        x_lo=model.lower, x_span=model.upper - model.lower,
    )
    span = model.upper - model.lower
    # The same models on scaled regressors x_s = (x - lo) / span.
    scaled_arx = np.array([[0.5 * span[0]], [0.5 * span[1]], [0.5 * model.lower.sum()]])
    prob = dataclasses.replace(prob, arx=scaled_arx)
    mdl = simwindows.WindowModel((1, 1), 1)
    theta = np.array([[1.0 * span[0]], [1.5 * span[1]], [model.lower[0] + 1.5 * model.lower[1]]])
    phi = np.concatenate([np.array([0.5, 0.5, 5.0, 5.0]), (theta.T).ravel()])
    win = simwindows.Windows(prob.records, 1, 400)
    fw = simwindows.forward_windows(prob, mdl, phi, win, np.ones(1))
    assert fw.cost == pytest.approx(0.0, abs=1e-18)


def test_guard_state_round_trip():
    model = _unstable_model()
    run = FreeRun(model)
    for _ in range(10):
        run.step([1.0])
    state = run.get_state()
    other = FreeRun(model)
    other.set_state(state)
    assert other.guard_count == run.guard_count and other.guarded == run.guarded
    np.testing.assert_array_equal(other.step([0.5]), run.step([0.5]))


def test_evaluate_reports_a_diverged_model(tmp_path: Path, capsys):
    model = _unstable_model()
    save_model(model, tmp_path / "m.json")
    ds = _narx_data(3, 500, 0.0)
    write_csv(ds, tmp_path / "d.csv")
    assert main(["evaluate", str(tmp_path / "m.json"), str(tmp_path / "d.csv"),
                 "--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert "DIVERGES" in out
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["diverged"] is True and rep["guarded_samples"] > 0


@pytest.mark.slow
def test_train_reports_a_free_run_that_runs_away_and_strict_fails(tmp_path: Path, capsys):
    # Trained on small inputs, validated on inputs ten times larger: the free run leaves the
    # training range far enough to be held by the guard, and train says so.
    write_csv(_narx_data(4, 3000, 0.01, amp=0.1), tmp_path / "train.csv")
    write_csv(_narx_data(5, 1000, 0.0, amp=3.0), tmp_path / "big.csv")
    args = ["train", "--data", str(tmp_path / "train.csv"), "--validation",
            str(tmp_path / "big.csv"), "--inputs", "u", "--outputs", "y", "--output-lags", "1",
            "--out", str(tmp_path / "m.json")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "WARNING:" in out and "big.csv" in out
    assert main([*args, "--strict"]) == 1
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["metrics"]["verdicts"]


def test_strict_fails_a_model_at_fault_not_a_guard_that_bounded_a_run():
    """A run the guard bounded on a few samples without diverging is reported but does not fail
    ``train --strict``; a diverging run, a worse-than-ARX or negative fit does."""
    from ebs_surrogate.identification.evaluation import _verdicts, strict_verdicts

    good = {"fit_percent": 90.0}
    rep = {"data": "a.csv", "diverged": False, "guarded_samples": 3, "n_samples": 6000,
           "outputs": {"y": good}, "arx": {"outputs": {"y": {"fit_percent": 60.0}}}}
    lines = _verdicts(rep)
    assert len(lines) == 1 and "guard bounded it on 3 of 6000 samples" in lines[0]
    assert strict_verdicts(lines) == []
    for change in ({"diverged": True}, {"outputs": {"y": {"fit_percent": -5.0}}},
                   {"arx": {"outputs": {"y": {"fit_percent": 95.0}}}}):
        lines = _verdicts({**rep, **change})
        assert strict_verdicts(lines), change
    assert strict_verdicts(["training KEPT ITS UNTRAINED START (...)"])


def test_a_poor_free_run_fit_is_said_in_plain_words():
    """A free run of 3.6 % beside an ARX of -1.2 % (a driven Van der Pol oscillator) passed
    without a word: better than the ARX and positive, yet useless in simulation."""
    from ebs_surrogate.identification.evaluation import _verdicts, strict_verdicts

    rep = {"data": "test.csv", "diverged": False, "guarded_samples": 0, "n_samples": 6000,
           "outputs": {"y": {"fit_percent": 3.6}}, "one_step": {"y": {"fit_percent": 96.0}},
           "arx": {"outputs": {"y": {"fit_percent": -1.2}}}}
    lines = _verdicts(rep)
    assert len(lines) == 1
    assert lines[0] == ("the CANFIS free run on test.csv misses more than half of the variation "
                        "of y (y 3.60 %, one-step 96.00 %): the model does not reproduce it in "
                        "simulation")
    assert strict_verdicts(lines) == []
    rep["outputs"]["y"]["fit_percent"] = 50.0
    assert _verdicts(rep) == []


def test_format_fit_fixed_width():
    assert format_fit(97.3612) == "  97.36 %"
    assert format_fit(-2.4e77) == " < -1e3 %"
    assert format_fit(None) == format_fit(float("nan")) == " diverged"
    assert len({len(format_fit(v)) for v in (1.0, -999.0, -1e9, None, 100.0)}) == 1


def test_default_partition_stays_small():
    st = make_structure(["a", "b", "c", "d", "e"], ["y1", "y2"], [1, 2], [1, 2])
    n = default_mfs(st)
    assert int(np.prod(n)) <= 32 and max(n) == 2
    # Outputs' lag-1 terms are partitioned first.
    names = st.term_names()
    assert n[names.index("y1(k-1)")] == 2 and n[names.index("y2(k-1)")] == 2
    assert default_mfs(make_structure(["u1", "u2"], ["y1", "y2"], [1], [1])) == (2, 2, 2, 2)


def test_default_partition_reaches_an_input_behind_a_dead_time():
    """With --input-lags 7,8,9 (a transport delay) the input had no lag-1 term and got no MF:
    the model could not bend with it.  Each signal's most recent term is partitioned."""
    st = make_structure(["u"], ["y"], [7, 8, 9], [1, 2])
    assert st.term_names() == ["u(k-7)", "u(k-8)", "u(k-9)", "y(k-1)", "y(k-2)"]
    assert default_mfs(st) == (2, 1, 1, 2, 1)


def test_parse_term():
    t = parse_term("y(k-1) - y(k-2)")
    assert t == Term("y", 1, (("y", 2, -1.0),))
    assert parse_term("u(k-1) - 2.5*y(k-1) + 1e-3*u(k-2)").plus == (("y", 1, -2.5),
                                                                     ("u", 2, 0.001))
    for bad in ["2*y(k-1)", "y(k-1) y(k-2)", "y(k+1)", ""]:
        with pytest.raises(ValueError):
            parse_term(bad)
    # A part that changes nothing, or a signal and lag named twice (a copy of another term).
    with pytest.raises(ValueError, match=r"u\(k-1\) has gain 0"):
        parse_term("y(k-1) + 0*u(k-1)")
    with pytest.raises(ValueError, match=r"y\(k-2\) appears twice"):
        parse_term("y(k-2) + 1e-3*y(k-2)")


@pytest.mark.slow
def test_cli_terms_listing_and_combined_term(tmp_path: Path, capsys):
    write_csv(_narx_data(6, 1500, 0.01), tmp_path / "t.csv")
    base = ["train", "--data", str(tmp_path / "t.csv"), "--inputs", "u", "--outputs", "y",
            "--output-lags", "1,2", "--term", "y(k-1) - y(k-2)"]
    assert main([*base, "--list-terms"]) == 0
    out = capsys.readouterr().out
    assert "u(k-1)" in out and "y(k-2)" in out and "y(k-1) - y(k-2)" in out
    assert main([*base, "--mfs", "1,2,1,1", "--out", str(tmp_path / "m.json")]) == 0
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["structure"]["terms"][-1] == {
        "signal": "y", "lag": 1, "plus": [{"signal": "y", "lag": 2, "gain": -1.0}]}
    assert main([*base, "--term", "z(k-1)", "--out", str(tmp_path / "x.json")]) == 2
    assert "--term: term `z` is neither an input nor an output" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_cli_terms_listing_keeps_its_columns_for_a_long_term(tmp_path: Path, capsys):
    """A combined term of 40 characters or more ran into the "default MFs" column (the
    actuator preset's first term, 45 characters, among them)."""
    write_csv(_narx_data(6, 500, 0.01), tmp_path / "t.csv")
    long = "u(k-1) - 0.1234*y(k-1) + 0.6543*y(k-2) - 0.5*u(k-2)"
    assert main(["train", "--data", str(tmp_path / "t.csv"), "--inputs", "u", "--outputs", "y",
                 "--output-lags", "1,2", "--term", long, "--list-terms"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if "default MFs" in line]
    assert len(rows) == 4 and long in rows[-1]
    assert len({line.index("default MFs") for line in rows}) == 1
    assert all(line[line.index("default MFs") - 1] == " "
               and line[line.index("default MFs") - 2] == " " for line in rows)


def test_cli_refuses_an_oversized_structure_up_front(tmp_path: Path, capsys):
    rng = np.random.default_rng(0)
    n = 400
    sig = {f"u{i}": rng.normal(size=n) for i in range(5)}
    sig.update({"y1": rng.normal(size=n), "y2": rng.normal(size=n)})
    write_csv(Dataset(np.arange(n) * 0.01, sig, {k: "" for k in sig}, "big.csv"),
              tmp_path / "big.csv")
    code = main(["train", "--data", str(tmp_path / "big.csv"), "--inputs",
                 "u0,u1,u2,u3,u4", "--outputs", "y1,y2", "--input-lags", "1,2",
                 "--output-lags", "1,2", "--mfs", "4", "--out", str(tmp_path / "m.json")])
    err = capsys.readouterr().err
    assert code == 2
    assert "rules" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "m.json").exists()


def _two_output_data(seed: int, n: int, scale: float) -> Dataset:
    """Two coupled outputs of a nonlinear NARX, the second multiplied by ``scale``."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-1.0, 1.0, n // 20 + 1), 20)[:n]
    y = np.zeros((n, 2))
    for k in range(1, n):
        a = y[k - 1, 0]
        y[k, 0] = 0.8 * a + 0.5 * np.tanh(3 * u[k - 1]) - 0.1 * a**2 * u[k - 1]
        y[k, 1] = 0.6 * y[k - 1, 1] + 0.4 * y[k - 1, 0] * abs(u[k - 1])
    y += 0.02 * rng.normal(size=y.shape)
    t = np.arange(n) * 0.01
    return Dataset(t, {"u": u, "a": y[:, 0], "b": scale * y[:, 1]}, {"u": "V", "a": "m", "b": "m"},
                   name=f"two{seed}.csv")


def test_simulation_focus_does_not_depend_on_the_units_of_an_output():
    """The outputs share the premises: with the one-step start's plain sum of squares the
    premises followed the output with the largest numbers, so a unit change of one output (bar
    or Pa) gave another model. A power-of-two scale is exact in floating point: the fits must
    be the same to rounding."""
    st = make_structure(["u"], ["a", "b"], [1], [1])
    fits = []
    for scale in (1.0, 4096.0):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model, _ = train_model([_two_output_data(1, 3000, scale)], st,
                                   TrainingSettings(n_mfs=(2, 2, 1)), name="two")
        rep = evaluate_model(model, _two_output_data(2, 1500, scale))
        fits.append([rep["outputs"][y]["fit_percent"] for y in ("a", "b")])
    np.testing.assert_allclose(fits[0], fits[1], rtol=0, atol=1e-9)


def test_a_static_map_that_extrapolates_wildly_is_not_said_to_diverge():
    """A map with no fed-back output cannot run away; where it leaves its outputs' range
    because its inputs left theirs, the verdict says that it extrapolates (it said DIVERGES,
    which reads as a recursion that blew up)."""
    st = NarxStructure(("u",), ("y",), (Term("u", 1),))
    cons = np.array([[[50.0], [0.0]]])  # one linear rule: y = 50 u
    params = canfis.CanfisParams((1,), (np.array([0.0]),), (np.array([0.0]),), cons)
    model = NarxModel("steep", st, params, 0.01, np.array([-1.0]), np.array([1.0]),
                      np.array([0.0]), output_lower=np.array([-50.0]),
                      output_upper=np.array([50.0]), arx=params)
    u = np.concatenate([np.linspace(-1.0, 1.0, 100), np.full(20, 4.0)])  # 4x the range
    ds = Dataset(np.arange(u.size) * 0.01, {"u": u, "y": 50.0 * np.clip(u, -1, 1)},
                 {"u": "V", "y": "m"}, name="beyond.csv")
    rep = evaluate_model(model, ds)
    assert rep["diverged"]
    line = next(v for v in rep["verdicts"] if "do not use this model" in v)
    assert line.startswith("the CANFIS map on beyond.csv EXTRAPOLATES WILDLY: where its inputs "
                           "leave the training range"), line
    assert "DIVERGES" not in " ".join(rep["verdicts"])
