"""Tests of the NARX structure, model document and free-run stepping."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ebs_surrogate.runtime import canfis
from ebs_surrogate.runtime.narx import FreeRun, NarxModel, NarxStructure, Term, simulate
from tests.models import WIDE, large_model, zero_arx


def random_params(n_mfs: tuple[int, ...], n_out: int, seed: int = 0) -> canfis.CanfisParams:
    rng = np.random.default_rng(seed)
    centers = tuple(np.sort(rng.uniform(-1, 1, n)) for n in n_mfs)
    log_widths = tuple(np.log(rng.uniform(0.3, 1.0, n)) for n in n_mfs)
    r = int(np.prod(n_mfs))
    cons = rng.normal(scale=0.3, size=(r, len(n_mfs) + 1, n_out))
    return canfis.CanfisParams(tuple(n_mfs), centers, log_widths, cons)


def dynamic_model(seed: int = 0) -> NarxModel:
    st = NarxStructure(
        ("u",),
        ("y1", "y2"),
        (Term("u", 1), Term("u", 2), Term("y1", 1), Term("y2", 1), Term("y1", 2)),
    )
    params = random_params((2, 1, 2, 1, 1), 2, seed)
    # Contracting feedback so free runs stay bounded.
    cons = np.array(params.consequents)
    cons[:, 2:5, :] *= 0.2
    params = canfis.CanfisParams(params.n_mfs, params.centers, params.log_widths, cons)
    return NarxModel(
        "dyn",
        st,
        params,
        0.001,
        -np.ones(5),
        np.ones(5),
        np.zeros(2),
        units={"u": "mm", "y1": "bar", "y2": "cm3"},
        output_lower=np.full(2, -WIDE),
        output_upper=np.full(2, WIDE),
        arx=zero_arx(-np.ones(5), np.ones(5), 2),
    )


def static_model() -> NarxModel:
    st = NarxStructure(("a", "b"), ("y1", "y2"), (Term("a", 1), Term("b", 1)))
    return NarxModel(
        "static",
        st,
        random_params((3, 2), 2, 1),
        0.001,
        -np.ones(2),
        np.ones(2),
        np.array([0.5, -0.5]),
        output_lower=np.full(2, -WIDE),
        output_upper=np.full(2, WIDE),
        arx=zero_arx(-np.ones(2), np.ones(2), 2),
    )


def reference_loop(model: NarxModel, U: np.ndarray, y0: np.ndarray) -> np.ndarray:
    """Direct transcription of the free-run definition, one sample at a time."""
    st = model.structure
    n = U.shape[0]
    Y = np.zeros((n, len(st.outputs)))
    Y[0] = y0
    for k in range(1, n):
        x = []
        for t in st.terms:
            i = k - t.lag
            if t.signal in st.inputs:
                x.append(U[max(i, 0), st.inputs.index(t.signal)])
            else:
                x.append(Y[max(i, 0), st.outputs.index(t.signal)])
        Y[k] = canfis.forward(model.params, np.array([x]))[0]
    return Y


@pytest.mark.parametrize("make", [dynamic_model, static_model])
def test_simulate_matches_definition(make):
    model = make()
    rng = np.random.default_rng(3)
    U = rng.uniform(-1, 1, size=(60, len(model.structure.inputs)))
    y0 = np.array([0.1, -0.2])
    Y, flags = simulate(model, U, y0=y0)
    np.testing.assert_allclose(Y, reference_loop(model, U, y0), rtol=1e-13, atol=1e-14)
    assert flags.shape == (60,)


def test_free_run_state_roundtrip_is_bit_identical():
    model = dynamic_model()
    run = FreeRun(model)
    rng = np.random.default_rng(0)
    for u in rng.uniform(-1, 1, 10):
        run.step([u])
    state = run.get_state()
    first = [run.step([u]).copy() for u in (0.3, -0.2, 0.7)]
    run.set_state(state)
    again = [run.step([u]).copy() for u in (0.3, -0.2, 0.7)]
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    other = FreeRun(model)
    other.set_state(json.loads(json.dumps(state)))
    assert np.array_equal(other.step([0.3]), first[0])


def test_step_values_is_step_without_the_arrays():
    """The FMU's per-sample call gives the same numbers and flags as `step`, and a new list."""
    model = dynamic_model()
    a, b = FreeRun(model), FreeRun(model)
    rng = np.random.default_rng(8)
    for u in rng.uniform(-4, 4, 200).tolist():  # beyond the range too: the guard acts
        ya = a.step([u])
        yb = b.step_values([u])
        assert ya.tolist() == yb
        assert (a.extrapolating, a.guarded) == (b.extrapolating, b.guarded)
        yb[0] = 1e9  # the caller's list is not the run's history
    assert a.guard_count == b.guard_count > 0
    assert a.get_state() == b.get_state()


def combined_limited_model() -> NarxModel:
    """A velocity-like combined term, a lower output limit and a tight output guard."""
    st = NarxStructure(("u",), ("y1", "y2"), (
        Term("u", 1, plus=(("y2", 1, -0.7),)), Term("y1", 1),
        Term("y2", 1, plus=(("y2", 2, -1.0), ("u", 2, 0.25))), Term("y2", 2)))
    params = random_params((2, 2, 1, 1), 2, seed=4)
    cons = np.array(params.consequents)
    cons[:, 1:4, :] *= 0.3
    params = canfis.CanfisParams(params.n_mfs, params.centers, params.log_widths, cons)
    return NarxModel("comb", st, params, 0.001, -np.ones(4), np.ones(4), np.zeros(2),
                     output_lower=np.array([-0.6, -0.8]), output_upper=np.array([0.7, 0.9]),
                     output_limits=(np.array([-0.3, -np.inf]), np.array([np.inf, 0.5])),
                     arx=zero_arx(-np.ones(4), np.ones(4), 2))


@pytest.mark.parametrize("make", [dynamic_model, combined_limited_model, large_model])
def test_the_shortcut_inside_the_data_is_the_general_path(make):
    """Where no guard acts, the free run's generated shortcut changes no bit and no flag."""
    model = make()
    fast, general = FreeRun(model), FreeRun(model)
    assert fast._inside is not None
    general._inside = None
    taken = [0, 0]
    inside = fast._inside

    def counted(uh, yh):
        y = inside(uh, yh)
        taken[y is None] += 1
        return y

    fast._inside = counted
    lo, span = float(model.lower[0]), float(model.upper[0] - model.lower[0])
    rng = np.random.default_rng(11)
    # Mostly inside the data, with excursions beyond it and one NaN input.
    U = lo + span * np.concatenate([rng.uniform(0.25, 0.75, 150), rng.uniform(-2, 3, 60),
                                    [np.nan], rng.uniform(0.25, 0.75, 60)])
    for u in U.tolist():
        ya, yb = fast.step_values([u]), general.step_values([u])
        assert ya == yb or (np.isnan(ya).tolist() == np.isnan(yb).tolist()
                            and np.array_equal(np.nan_to_num(ya), np.nan_to_num(yb)))
        assert (fast.extrapolating, fast.guarded) == (general.extrapolating, general.guarded)
    assert fast.guard_count == general.guard_count > 0
    assert fast.get_state() == general.get_state()
    assert taken[0] > 50 and taken[1] > 10  # both paths ran


def test_clamp_and_extrapolation_flag():
    model = static_model()
    U = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 0.0]])
    Y, flags = simulate(model, U)
    assert flags.tolist() == [False, False, True]
    Yc, flags_c = simulate(model, U, clamp=True)
    edge = canfis.forward(model.params, np.array([[1.0, 0.0]]))[0]
    np.testing.assert_allclose(Yc[2], edge)
    assert flags_c[2]
    assert not np.allclose(Y[2], Yc[2])


def test_document_roundtrip_exact():
    model = dynamic_model(5)
    doc = json.loads(json.dumps(model.to_document()))
    back = NarxModel.from_document(doc)
    assert back.to_document() == model.to_document()
    for a, b in zip(back.params.centers, model.params.centers, strict=True):
        assert np.array_equal(a, b)
    assert np.array_equal(back.params.consequents, model.params.consequents)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.update(version=99), "version"),
        (lambda d: d.update(format="other"), "format"),
        (lambda d: d.pop("canfis"), "missing field"),
        (lambda d: d["training_range"].update(lower=[0.0]), "lower"),
        (lambda d: d["structure"]["terms"].append({"signal": "zz", "lag": 1}), "zz"),
        (lambda d: d["structure"]["terms"][0].update(lag=0), "lag"),
        (lambda d: d.update(sample_time=-1), "sample_time"),
    ],
)
def test_document_rejects_bad_fields(edit, match):
    doc = json.loads(json.dumps(dynamic_model().to_document()))
    edit(doc)
    with pytest.raises(ValueError, match=match):
        NarxModel.from_document(doc)


def test_structure_rejects_duplicates_and_unknown_terms():
    with pytest.raises(ValueError, match="twice"):
        NarxStructure(("a",), ("a",), (Term("a", 1),))
    with pytest.raises(ValueError, match="neither"):
        NarxStructure(("a",), ("y",), (Term("b", 1),))
