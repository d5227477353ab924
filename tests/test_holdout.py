"""The held-out fifth of the training data and the shrinkage chosen on it."""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path
from unittest.mock import patch

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.data import Dataset, write_csv
from ebs_surrogate.errors import DataError
from ebs_surrogate.identification import ridgechoice, training
from ebs_surrogate.identification.evaluation import evaluate_model
from ebs_surrogate.identification.holdout import block_folds, held_records
from ebs_surrogate.identification.identify import (
    TrainingSettings,
    placeholder_params,
    simulation_problem,
    train_model,
)
from ebs_surrogate.identification.regressors import (
    default_mfs,
    free_run,
    make_structure,
    stack_matrices,
)
from ebs_surrogate.identification.ridgechoice import HOLDOUT_RIDGES, candidates, pick_ridge
from ebs_surrogate.identification.training import fit_canfis
from ebs_surrogate.runtime.narx import NarxModel

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from systems import make_records  # noqa: E402


def test_blocks_go_round_the_five_folds_over_all_records():
    folds, block = block_folds([2003, 1002], 3, 500)
    assert block == 500  # (2000 + 999) // 5 = 599 predicted samples per block at most
    assert folds.shape == (2000 + 999,)
    # Record 1: blocks 0-3 at rows 0, 500, 1000, 1500; the count runs on into record 2, whose
    # blocks start at its first row (2000) and 2500.
    starts = [0, 500, 1000, 1500, 2000, 2500]
    for g, start in enumerate(starts):
        stop = starts[g + 1] if g + 1 < len(starts) else folds.size
        assert (folds[start:stop] == g % 5).all(), g
    assert set(np.unique(folds)) == {0, 1, 2, 3, 4}


def test_records_too_short_have_no_folds():
    folds, block = block_folds([90], 2, 500)  # 88 predicted samples: blocks of 17 < 10 * 2
    assert block == 0 and (folds == -1).all()


def test_held_records_are_the_held_rows_with_their_history():
    n, lag = 1200, 2
    u = np.arange(n, dtype=float)[:, None]
    y = -u
    folds, block = block_folds([n], lag, 100)
    recs = held_records([(u, y)], lag, folds == 1)
    assert block == 100 and len(recs) == 3  # blocks 1, 6 and the last one, 11 (98 rows)
    for (ur, yr), g in zip(recs, (1, 6), strict=False):
        # Row r is sample lag + r; a record starts with its `lag` samples of history.
        assert ur[0, 0] == g * block and ur.shape[0] == block + lag
        assert np.array_equal(yr, -ur)
    assert recs[2][0].shape[0] == 98 + lag and recs[2][0][-1, 0] == n - 1


def test_holdout_needs_records_to_choose_on():
    rng = np.random.default_rng(0)
    X, Y = rng.uniform(size=(200, 2)), rng.uniform(size=(200, 1))
    with pytest.raises(DataError, match="holdout"):
        fit_canfis(X, Y, 2, ridge="holdout")


def test_folds_of_the_wrong_shape_or_a_single_fold_are_refused():
    train, _, _ = _tanks(3, 0.25)
    st = make_structure(["pump1", "pump2"], ["level1", "level2"], [1], [1])
    X, Y = stack_matrices([train], st)
    folds, _ = block_folds([train.n_samples], st.max_lag, 500)
    shell = NarxModel(name="s", structure=st, params=placeholder_params(st, (2, 1, 1, 1)),
                      sample_time=train.sample_time, lower=X.min(0), upper=X.max(0),
                      initial_outputs=Y[0], output_lower=Y.min(0), output_upper=Y.max(0))
    sim = simulation_problem(st, [train], shell.guard_bounds(), 500)
    kw = dict(ridge="holdout", focus="simulation", simulation=sim, max_iter=0, sim_max_iter=0)
    with pytest.raises(DataError, match=r"`folds` has shape \(\d+,\), expected"):
        fit_canfis(X, Y, (2, 1, 1, 1), folds=folds[:-1], **kw)
    with pytest.raises(DataError, match="at least two, every row in one"):
        fit_canfis(X, Y, (2, 1, 1, 1), folds=np.zeros_like(folds), **kw)
    with pytest.raises(DataError, match="at least two, every row in one"):
        fit_canfis(X, Y, (2, 1, 1, 1), folds=np.full_like(folds, -1), **kw)


def _tanks(seed: int, scale: float) -> tuple[Dataset, Dataset, Dataset]:
    return make_records("coupled_tanks", seed, scale=scale)


@pytest.mark.slow
def test_shrinkage_chosen_on_held_out_data_keeps_the_coupled_tanks_near_the_arx_or_above():
    """Seed 12 of the two coupled tanks: GCV alone chose a shrinkage of 2e-11 and the free run
    on the test record diverged (63 / 20 % against the ARX's 85 / 82 %)."""
    train, val, test = _tanks(12, 1.0)
    st = make_structure(["pump1", "pump2"], ["level1", "level2"], [1, 2], [1, 2])
    mfs = default_mfs(st)  # what `train` uses without --mfs (16 rules here)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, res = train_model([train], st, TrainingSettings(n_mfs=mfs), name="tanks")
        gcv, _ = train_model([train], st, TrainingSettings(n_mfs=mfs, ridge="gcv"),
                             name="tanks")
    fit = model.provenance["fit"]
    assert fit["ridge_rule"] == "free run on unseen data"
    assert "5-fold blocked cross-validation" in fit["chosen_on"]
    lams = [lam for lam, _ in fit["ridge_scores"]]
    lam_gcv = gcv.provenance["fit"]["ridge"]
    assert lams == [lam_gcv, *(lam for lam in HOLDOUT_RIDGES if lam > lam_gcv)]
    assert fit["ridge"] == res.ridge != gcv.provenance["fit"]["ridge"]
    for rec in (val, test):
        rep = evaluate_model(model, rec)
        assert not rep["diverged"]
        for out in st.outputs:
            assert rep["outputs"][out]["fit_percent"] >= (
                rep["arx"]["outputs"][out]["fit_percent"] - 2.0), (rec.name, out)
    # The model GCV alone gives is the one this replaces: it diverges on the test record.
    assert evaluate_model(gcv, test)["diverged"]


def test_a_fold_is_left_out_of_the_least_squares_it_is_scored_on():
    """Corrupt the one-step targets of fold 0's rows (premises fixed: no one-step iterations;
    GCV's weight fixed, so both runs try the same candidates).  Fold 0's scores must not
    change -- its candidates are fitted on the other folds and run free on the records -- and
    the other folds' scores must, since they are fitted on those rows."""
    train, _, _ = _tanks(3, 0.25)
    st = make_structure(["pump1", "pump2"], ["level1", "level2"], [1], [1])
    X, Y = stack_matrices([train], st)
    folds, block = block_folds([train.n_samples], st.max_lag, 500)
    assert block
    shell = NarxModel(name="s", structure=st, params=placeholder_params(st, (2, 2, 1, 1)),
                      sample_time=train.sample_time, lower=X.min(0), upper=X.max(0),
                      initial_outputs=Y[0], output_lower=Y.min(0), output_upper=Y.max(0))
    sim = simulation_problem(st, [train], shell.guard_bounds(), 500)
    Y_bad = Y.copy()
    Y_bad[folds == 0] += 10.0 * Y.std(axis=0)
    seen = []
    for y in (Y, Y_bad):
        with patch.object(ridgechoice, "windowed_costs", _recording(seen)), \
                patch.object(training, "gcv_ridge", lambda *a: 1e-3):
            fit_canfis(X, y, (2, 2, 1, 1), ridge="holdout", focus="simulation",
                       simulation=sim, sim_max_iter=0, folds=folds, max_iter=0)
    # The calls run fold by fold, candidate by candidate: the first len(cands) are fold 0's.
    n_cands = len(seen) // 2 // 5
    fold0 = [seen[:n_cands], seen[len(seen) // 2: len(seen) // 2 + n_cands]]
    for a, b in zip(*fold0, strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-9)
    later = [seen[n_cands: len(seen) // 2], seen[len(seen) // 2 + n_cands:]]
    assert any(not np.allclose(a, b) for a, b in zip(*later, strict=True))


def _recording(seen: list[np.ndarray]):
    real = ridgechoice.windowed_costs

    def wrapped(*args, **kwargs):
        out = real(*args, **kwargs)
        seen.extend(out.copy())  # one row per candidate
        return out
    return wrapped


def _first_order(n: int, seed: int) -> Dataset:
    """y(k) = 0.9 y(k-1) + 0.3 tanh(2 u(k-1)) plus a little output noise."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-1, 1, n // 25 + 1), 25)[:n]
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.9 * y[k - 1] + 0.3 * np.tanh(2 * u[k - 1])
    y += 0.005 * rng.standard_normal(n)
    return Dataset(np.arange(n) * 0.01, {"u": u, "y": y}, {"u": "V", "y": "m"}, name="r.csv")


def test_train_says_how_the_shrinkage_was_chosen(tmp_path: Path, capsys):
    base = ["train", "--inputs", "u", "--outputs", "y", "--output-lags", "1"]
    write_csv(_first_order(1500, 1), tmp_path / "long.csv")
    write_csv(_first_order(45, 2), tmp_path / "short.csv")  # 44 rows: blocks of 8 < 10
    assert main([*base, "--data", str(tmp_path / "long.csv"), "--out",
                 str(tmp_path / "a.json")]) == 0
    out = capsys.readouterr().out
    assert "(free run: training records, 5-fold blocked cross-validation (blocks of 299 " \
           "samples))" in out
    fit = json.loads((tmp_path / "a.json").read_text())["provenance"]["fit"]
    assert fit["ridge_rule"] == "free run on unseen data" and len(fit["ridge_scores"]) >= 2
    assert main([*base, "--data", str(tmp_path / "short.csv"), "--out",
                 str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    assert "(GCV: training records (too short for cross-validation))" in out
    # A long record with a window shorter than a block names the window, not the record.
    assert main([*base, "--data", str(tmp_path / "long.csv"), "--window", "3", "--out",
                 str(tmp_path / "w.json")]) == 0
    assert ("(GCV: training records (the free-run window of 3 samples is shorter than the 10 "
            "a cross-validation block needs))") in capsys.readouterr().out
    assert main([*base, "--data", str(tmp_path / "long.csv"), "--validation",
                 str(tmp_path / "short.csv"), "--out", str(tmp_path / "c.json")]) == 0
    assert "(free run: validation records)" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:  # argparse: one line, exit code 2
        main([*base, "--data", str(tmp_path / "long.csv"), "--ridge", "often",
              "--out", str(tmp_path / "d.json")])
    assert exc.value.code == 2
    assert "expected 'auto', 'gcv' or a number >= 0, got 'often'" in capsys.readouterr().err
    assert not (tmp_path / "d.json").exists()


def test_validation_records_the_arx_runs_best_on_keep_the_arx_and_say_so():
    """Validation outputs made by the training data's own ARX: no CANFIS iterate can match
    the ARX embedded in the rule grid there (its validation cost is zero)."""
    train = _first_order(1500, 3)
    st = make_structure(["u"], ["y"], [1], [1])
    settings = TrainingSettings(n_mfs=(2, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first, _ = train_model([train], st, settings, name="m")
        drive = _first_order(800, 4)
        y_arx, _ = free_run(first.arx_model(), drive)
        val = Dataset(drive.time, {"u": drive["u"], "y": y_arx[:, 0]}, drive.units, "arx.csv")
        model, res = train_model([train], st, settings, name="m", validation=[val])
    assert res.kept_arx and model.provenance["fit"]["kept_arx"]
    assert not res.kept_start
    assert any("KEPT THE ARX" in v for v in model.metrics["verdicts"])
    y_model, _ = free_run(model, val)
    np.testing.assert_allclose(y_model, y_arx, rtol=0, atol=1e-9 * np.ptp(y_arx))
    # Without the validation records the same data give a model that is not the ARX.
    assert not first.provenance["fit"]["kept_arx"]


def test_gcv_is_kept_unless_another_weight_wins_by_one_standard_error():
    cands = candidates(1e-9)
    assert cands == [1e-9, *HOLDOUT_RIDGES]
    # both sides of GCV's weight (GCV can pull every rule to an ARX that noise has biased)
    assert candidates(1e3) == [1e3, *HOLDOUT_RIDGES]
    assert candidates(1.0) == [1.0, *(lam for lam in HOLDOUT_RIDGES if lam != 1.0)]
    rng = np.random.default_rng(0)
    base = rng.uniform(1.0, 2.0, 40)
    noise = rng.normal(0.0, 0.1, 40)
    noise -= noise.mean()
    costs = [base + 0.1 for _ in cands]
    costs[0] = base  # GCV's
    # 1e-2 lower in total (by 0.2) but by less than one standard error (about 0.63): GCV stays.
    costs[cands.index(1e-2)] = base - 0.005 + noise
    lam, scores = pick_ridge(cands, 1e-9, costs)
    assert lam == 1e-9 and min(scores, key=lambda s: s[1])[0] == 1e-2
    # Lower in every window by more than its scatter: it wins.
    costs[cands.index(1e-2)] = base - 0.5 + 0.01 * noise
    assert pick_ridge(cands, 1e-9, costs)[0] == 1e-2
    # GCV's free run not finite: the best finite candidate wins whatever the scatter.
    costs[0] = np.full(40, np.inf)
    costs[cands.index(1e-2)] = base + noise
    assert pick_ridge(cands, 1e-9, costs)[0] == 1e-2
    # a smaller weight than GCV's wins the same way
    high = candidates(1e3)
    costs = [base + 0.1 for _ in high]
    costs[0] = base
    costs[high.index(1.0)] = base - 0.5 + 0.01 * noise
    assert pick_ridge(high, 1e3, costs)[0] == 1.0


def test_mfs_auto_puts_the_mfs_where_the_system_bends():
    """y(k) = 0.9 y(k-1) + 0.3 tanh(2 u(k-1)): nonlinear in u alone. The search (free-run
    scores of candidates trained as the model is, with the simulation focus) gives u(k-1) a
    second MF and leaves y(k-1), on which the system is linear, at one; a third MF on u, or a
    second on y, gains nothing on the validation record, so the search stops."""
    from ebs_surrogate.identification.mfs_search import select_mfs
    from ebs_surrogate.identification.regressors import make_structure

    st = make_structure(["u"], ["y"], [1], [1])
    tried: dict[tuple[int, ...], float] = {}
    chosen = select_mfs([_first_order(2000, 1)], st, validation=[_first_order(1000, 2)],
                        callback=lambda cand, score: tried.setdefault(cand, score))
    assert chosen == (2, 1)
    assert tried[(2, 1)] < tried[(1, 2)] < tried[(1, 1)]  # u bends, y does not
