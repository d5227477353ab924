"""Tests of the CANFIS model maths (membership, firing, forward, Jacobian, serialisation)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ebs_surrogate.identification import jacobians
from ebs_surrogate.runtime import canfis
from ebs_surrogate.runtime import model as runtime_model


def _random_params(seed: int, n_mfs: tuple[int, ...], m: int) -> canfis.CanfisParams:
    rng = np.random.default_rng(seed)
    d = len(n_mfs)
    r = math.prod(n_mfs)
    return canfis.CanfisParams(
        n_mfs,
        tuple(np.sort(rng.uniform(-1, 1, n)) for n in n_mfs),
        tuple(rng.uniform(-1.5, 0.0, n) for n in n_mfs),
        rng.normal(size=(r, d + 1, m)),
    )


structures = st.tuples(
    st.lists(st.integers(1, 3), min_size=1, max_size=3).map(tuple), st.integers(1, 3)
)


@settings(max_examples=30, deadline=None)
@given(structures, st.integers(0, 2**31))
def test_output_jacobian_matches_finite_differences(struct, seed):
    n_mfs, m = struct
    params = _random_params(seed, n_mfs, m)
    x = np.random.default_rng(seed + 1).uniform(-1.5, 1.5, (5, len(n_mfs)))
    jac = jacobians.output_jacobian(params, x)
    v = jacobians.premise_vector(params)
    fd = np.empty_like(jac)
    for k in range(v.size):
        h = 1e-6 * max(1.0, abs(v[k]))
        outs = []
        for sign in (1, -1):
            vv = v.copy()
            vv[k] += sign * h
            pr = jacobians.premises_from_vector(n_mfs, vv)
            outs.append(canfis.forward(
                canfis.CanfisParams(n_mfs, pr.centers, pr.log_widths, params.consequents), x))
        fd[:, :, k] = (outs[0] - outs[1]) / (2 * h)
    np.testing.assert_allclose(jac, fd, rtol=1e-5, atol=1e-7)
    mm, jac2 = jacobians.design_and_output_jacobian(params, x)
    np.testing.assert_array_equal(jac2, jac)
    np.testing.assert_array_equal(mm, jacobians.design_matrix(params, x))


@settings(max_examples=40, deadline=None)
@given(structures, st.integers(0, 2**31), st.floats(-1e6, 1e6), st.floats(-1e6, 1e6))
def test_firing_sums_to_one_and_is_finite_far_away(struct, seed, a, b):
    n_mfs, m = struct
    params = _random_params(seed, n_mfs, m)
    d = len(n_mfs)
    x = np.array([[a] * d, [b] * d, [1e6] * d, [-1e6] * d, [0.0] * d])
    w = canfis.normalized_firing(params, x)
    assert w.shape == (5, params.n_rules)
    assert np.all(np.isfinite(w))
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(canfis.forward(params, x)))


@settings(max_examples=40, deadline=None)
@given(structures, st.integers(0, 2**31))
def test_params_dict_round_trip_is_exact(struct, seed):
    n_mfs, m = struct
    params = _random_params(seed, n_mfs, m)
    data = json.loads(json.dumps(runtime_model.params_to_dict(params)))
    back = runtime_model.params_from_dict(data)
    assert back.n_mfs == params.n_mfs
    for a, b in zip(back.centers + back.log_widths, params.centers + params.log_widths,
                    strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(back.consequents, params.consequents)


def test_forward_matches_naive_formula():
    params = _random_params(3, (2, 3), 2)
    x = np.random.default_rng(0).uniform(-1, 1, (7, 2))
    out = np.zeros((7, 2))
    for n in range(7):
        num, den = np.zeros(2), 0.0
        for r in range(6):
            k0, k1 = divmod(r, 3)
            w = 1.0
            for i, k in ((0, k0), (1, k1)):
                s = math.exp(params.log_widths[i][k])
                w *= math.exp(-0.5 * ((x[n, i] - params.centers[i][k]) / s) ** 2)
            c = params.consequents[r, :2].T @ x[n] + params.consequents[r, 2]
            num += w * c
            den += w
        out[n] = num / den
    np.testing.assert_allclose(canfis.forward(params, x), out, rtol=1e-12, atol=1e-14)
    theta = params.consequents.reshape(-1, 2)
    np.testing.assert_allclose(jacobians.design_matrix(params, x) @ theta, out, rtol=1e-12,
                               atol=1e-14)


@pytest.mark.parametrize("n_mfs", [(4, 4), (1, 1, 4, 1), (3, 1, 4, 1), (1, 3, 1, 1, 1), (1,)])
def test_evaluator_matches_forward(n_mfs):
    params = _random_params(7, n_mfs, 2)
    ev = canfis.Evaluator(params)
    xs = np.random.default_rng(1).uniform(-2, 2, (50, len(n_mfs)))
    got = np.array([ev(x) for x in xs])
    want = canfis.forward(params, xs)
    scale = np.abs(want).max(axis=0)
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13 * scale.max())
    # Far away (every rule underflows without the log-sum-exp shift) and moderately far (the
    # sum of exp(log W) just below the shift threshold) both take the shifted path.
    for far in (np.full(len(n_mfs), 1e6), np.full(len(n_mfs), 6.0), np.full(len(n_mfs), -7.5)):
        out = ev(far)
        assert np.all(np.isfinite(out))
        ref = canfis.forward(params, far[None, :])[0]
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("n_mfs", [(3, 4, 1), (2, 2, 2, 2, 2, 2), (1, 1, 1)])
def test_straight_line_and_numpy_paths_agree(n_mfs):
    """Small models run as generated Python, large ones through numpy; both equal `forward`."""
    params = _random_params(11, n_mfs, 2)
    ev = canfis.Evaluator(params)
    coeffs = params.n_rules * 2 * (len(n_mfs) + 1)
    assert (ev._straight is not None) == (coeffs <= canfis.STRAIGHT_LINE_LIMIT)
    xs = np.random.default_rng(3).uniform(-3, 3, (200, len(n_mfs)))
    want = canfis.forward(params, xs)
    tol = 1e-12 * np.abs(want).max()
    for x, w in zip(xs.tolist(), want, strict=True):  # plain lists, as a free run passes
        got = ev.values(x)
        assert isinstance(got, list) and len(got) == 2
        np.testing.assert_allclose(got, w, rtol=1e-12, atol=tol)
        np.testing.assert_allclose(ev._numpy(x), w, rtol=1e-12, atol=tol)


def test_straight_line_falls_back_where_it_cannot_work():
    params = _random_params(5, (3, 2), 1)
    # A width so small that its folded constant overflows: no straight line, the numpy path.
    narrow = canfis.CanfisParams(params.n_mfs, params.centers,
                                 (np.array([-400.0, 0.0, 0.0]), params.log_widths[1]),
                                 params.consequents)
    ev = canfis.Evaluator(narrow)
    assert ev._straight is None
    with np.errstate(all="ignore"):  # that path overflows on such a width, as it always did
        np.testing.assert_array_equal(ev.values([0.3, 0.1]), ev._numpy([0.3, 0.1]))
    # Far outside (every firing underflows) the straight line hands over to the shifted path.
    ev = canfis.Evaluator(params)
    far = [1e5, -1e5]
    np.testing.assert_allclose(ev.values(far), canfis.forward(params, np.array([far]))[0],
                               rtol=1e-12)
    assert math.isnan(ev.values([math.nan, 0.0])[0])  # NaN in, NaN out, no exception


def test_straight_line_function_is_freed_with_its_evaluator():
    """No reference cycle: an FMU instance's generated code goes when the instance goes."""
    import gc
    import weakref

    ev = canfis.Evaluator(_random_params(2, (3, 4, 1), 2))
    ref = weakref.ref(ev._straight)
    gc.disable()
    try:
        del ev
        assert ref() is None
    finally:
        gc.enable()


def test_params_shape_validation_message():
    good = _random_params(0, (4, 4), 2)
    with pytest.raises(ValueError, match=r"`consequents` has shape \(15, 3, 2\), expected "
                                         r"\(16, 3, 2\)"):
        canfis.CanfisParams(good.n_mfs, good.centers, good.log_widths, np.zeros((15, 3, 2)))
    with pytest.raises(ValueError, match=r"`centers\[1\]` has shape \(3,\), expected \(4,\)"):
        canfis.CanfisParams(good.n_mfs, (good.centers[0], np.zeros(3)), good.log_widths,
                            good.consequents)
    with pytest.raises(ValueError, match=r"`n_mfs\[0\]` must be an integer >= 1"):
        canfis.Premises((0,), (np.zeros(0),), (np.zeros(0),))


def test_params_from_dict_rejects_bad_input():
    data = runtime_model.params_to_dict(_random_params(0, (2, 2), 1))
    with pytest.raises(ValueError, match="miss keys"):
        runtime_model.params_from_dict({k: v for k, v in data.items() if k != "centers"})
    with pytest.raises(ValueError, match=r"`canfis\.centers\[0\]\[1\]` must be a number"):
        runtime_model.params_from_dict({**data, "centers": [[0.0, "x"], [0.0, 1.0]]})
    with pytest.raises(ValueError, match=r"`canfis\.consequents` must contain only numbers"):
        runtime_model.params_from_dict({**data, "consequents": [[["a"]]]})
    with pytest.raises(ValueError, match=r"`consequents` has shape"):
        runtime_model.params_from_dict({**data, "consequents": [[[1.0]]]})
    with pytest.raises(ValueError, match=r"`canfis\.n_mfs` must be a non-empty list of integers"):
        runtime_model.params_from_dict({**data, "n_mfs": [2.0, 2]})


def test_params_are_frozen_and_read_only():
    params = _random_params(0, (2, 2), 1)
    with pytest.raises(AttributeError):
        params.n_mfs = (3, 3)  # type: ignore[misc]
    with pytest.raises(ValueError):
        params.consequents[0, 0, 0] = 1.0
    assert (params.n_inputs, params.n_outputs, params.n_rules) == (2, 1, 4)
