"""Layers of Sec. 3.1: naive twin == fast kernel, fused == unfused, central-difference gradients.

Every check runs in float64. Gradients are compared through the scalar
f = sum(y * R) for a fixed random R, so dL/dy = R.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from refdop.nn import layers as L
from refdop.nn.fused import conv_pool_backward, conv_pool_forward, outer_sum

SETTINGS = settings(max_examples=15, deadline=None, derandomize=True)


def numerical_grad(f, a: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences (f(a + h e_i) - f(a - h e_i)) / 2h, perturbing `a` in place."""
    g = np.zeros_like(a)
    flat, gflat = a.reshape(-1), g.reshape(-1)
    for i in range(flat.size):
        old = flat[i]
        flat[i] = old + h
        fp = f()
        flat[i] = old - h
        fm = f()
        flat[i] = old
        gflat[i] = (fp - fm) / (2 * h)
    return g


def rel_error(mine: np.ndarray, theirs: np.ndarray) -> float:
    """||mine - theirs|| / (||mine|| + ||theirs||), 0 when both are 0."""
    den = np.linalg.norm(mine) + np.linalg.norm(theirs)
    return float(np.linalg.norm(mine - theirs) / den) if den > 0 else 0.0


def assert_grad(name, analytic, numeric, tol=1e-6):
    err = rel_error(analytic, numeric)
    assert err < tol, f"{name}: relative error {err:.2e}\nmine:\n{analytic}\ntheirs:\n{numeric}"


conv_case = st.fixed_dictionaries(dict(
    B=st.integers(1, 3), C=st.integers(1, 2), H=st.integers(3, 8), W=st.integers(3, 8),
    F=st.integers(1, 3), k=st.sampled_from([1, 2, 3]), stride=st.integers(1, 2),
    pad=st.integers(0, 1), seed=st.integers(0, 2**31)))


def _conv_inputs(c):
    rng = np.random.default_rng(c["seed"])
    x = rng.standard_normal((c["B"], c["C"], c["H"], c["W"]))
    w = rng.standard_normal((c["F"], c["C"], c["k"], c["k"]))
    b = rng.standard_normal(c["F"])
    return rng, x, w, b


# --- conv2d -----------------------------------------------------------------------------------
@SETTINGS
@given(conv_case)
def test_conv2d_fast_equals_naive(c):
    _, x, w, b = _conv_inputs(c)
    y, cache = L.conv2d_forward(x, w, b, c["stride"], c["pad"])
    yn, cache_n = L.conv2d_forward_naive(x, w, b, c["stride"], c["pad"])
    Ho = (c["H"] + 2 * c["pad"] - c["k"]) // c["stride"] + 1
    assert y.shape == (c["B"], c["F"], Ho, (c["W"] + 2 * c["pad"] - c["k"]) // c["stride"] + 1)
    np.testing.assert_allclose(y, yn, rtol=0, atol=1e-12)
    dy = np.random.default_rng(1).standard_normal(y.shape)
    dx, g = L.conv2d_backward(dy, cache)
    dxn, gn = L.conv2d_backward_naive(dy, cache_n)
    np.testing.assert_allclose(dx, dxn, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g["w"], gn["w"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(g["b"], gn["b"], rtol=0, atol=1e-12)


@SETTINGS
@given(conv_case)
def test_conv2d_gradcheck(c):
    rng, x, w, b = _conv_inputs(c)
    R = rng.standard_normal(L.conv2d_forward(x, w, b, c["stride"], c["pad"])[0].shape)

    def f():
        return float(np.sum(L.conv2d_forward(x, w, b, c["stride"], c["pad"])[0] * R))

    dx, g = L.conv2d_backward(R, L.conv2d_forward(x, w, b, c["stride"], c["pad"])[1])
    assert_grad("dx", dx, numerical_grad(f, x))
    assert_grad("dw", g["w"], numerical_grad(f, w))
    assert_grad("db", g["b"], numerical_grad(f, b))


def test_conv2d_on_paper():
    """A 1-channel 3x3 image, a 3x3 kernel of ones, pad 1: each output sums its neighbours."""
    x = np.arange(9.0).reshape(1, 1, 3, 3)
    y, _ = L.conv2d_forward(x, np.ones((1, 1, 3, 3)), np.array([0.5]), 1, 1)
    expected = np.array([[8, 15, 12], [21, 36, 27], [20, 33, 24]]) + 0.5
    np.testing.assert_array_equal(y[0, 0], expected)


# --- max-pool ---------------------------------------------------------------------------------
pool_case = st.fixed_dictionaries(dict(B=st.integers(1, 3), C=st.integers(1, 3),
                                       H=st.integers(2, 7), W=st.integers(2, 7),
                                       seed=st.integers(0, 2**31), ties=st.booleans()))


def _pool_input(c):
    rng = np.random.default_rng(c["seed"])
    shape = (c["B"], c["C"], c["H"], c["W"])
    # small integers make ties common: the first maximum must win, in both twins
    return rng.integers(0, 3, shape).astype(np.float64) if c["ties"] else rng.standard_normal(shape)


@SETTINGS
@given(pool_case)
def test_maxpool_fast_equals_naive(c):
    x = _pool_input(c)
    y, cache = L.maxpool2x2_forward(x)
    yn, cache_n = L.maxpool2x2_forward_naive(x)
    assert y.shape == (c["B"], c["C"], c["H"] // 2, c["W"] // 2)
    np.testing.assert_array_equal(y, yn)
    dy = np.random.default_rng(2).standard_normal(y.shape)
    np.testing.assert_array_equal(L.maxpool2x2_backward(dy, cache)[0],
                                  L.maxpool2x2_backward_naive(dy, cache_n)[0])


@SETTINGS
@given(pool_case.filter(lambda c: not c["ties"]))
def test_maxpool_gradcheck(c):
    x = _pool_input(c)
    R = np.random.default_rng(3).standard_normal(L.maxpool2x2_forward(x)[0].shape)
    dx, g = L.maxpool2x2_backward(R, L.maxpool2x2_forward(x)[1])
    assert g == {}
    assert_grad("dx", dx, numerical_grad(lambda: float(np.sum(L.maxpool2x2_forward(x)[0] * R)), x))


def test_maxpool_ties_go_to_first_and_odd_edge_is_dropped():
    x = np.array([[[[1.0, 1.0, 9.0], [1.0, 0.0, 9.0], [9.0, 9.0, 9.0]]]])
    y, cache = L.maxpool2x2_forward(x)
    assert y.shape == (1, 1, 1, 1) and y[0, 0, 0, 0] == 1.0
    dx, _ = L.maxpool2x2_backward(np.array([[[[5.0]]]]), cache)
    expected = np.zeros_like(x)
    expected[0, 0, 0, 0] = 5.0  # first of the three tied 1s; the odd row/column get nothing
    np.testing.assert_array_equal(dx, expected)


# --- dense and ReLU ---------------------------------------------------------------------------
dense_case = st.fixed_dictionaries(dict(B=st.integers(1, 4), D_in=st.integers(1, 6),
                                        D_out=st.integers(1, 5), seed=st.integers(0, 2**31)))


@SETTINGS
@given(dense_case)
def test_dense_fast_equals_naive_and_gradcheck(c):
    rng = np.random.default_rng(c["seed"])
    x = rng.standard_normal((c["B"], c["D_in"]))
    w = rng.standard_normal((c["D_out"], c["D_in"]))
    b = rng.standard_normal(c["D_out"])
    y, cache = L.dense_forward(x, w, b)
    yn, cache_n = L.dense_forward_naive(x, w, b)
    np.testing.assert_allclose(y, yn, rtol=0, atol=1e-12)
    R = rng.standard_normal(y.shape)
    dx, g = L.dense_backward(R, cache)
    dxn, gn = L.dense_backward_naive(R, cache_n)
    for mine, theirs in ((dx, dxn), (g["w"], gn["w"]), (g["b"], gn["b"])):
        np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-12)

    def f():
        return float(np.sum(L.dense_forward(x, w, b)[0] * R))

    assert_grad("dx", dx, numerical_grad(f, x))
    assert_grad("dw", g["w"], numerical_grad(f, w))
    assert_grad("db", g["b"], numerical_grad(f, b))


@SETTINGS
@given(st.integers(0, 2**31), st.integers(1, 20))
def test_relu_fast_equals_naive_and_gradcheck(seed, n):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((2, n))
    x[0, 0] = 0.0  # the kink: sub-gradient 0, in both twins
    y, cache = L.relu_forward(x)
    yn, cache_n = L.relu_forward_naive(x)
    np.testing.assert_array_equal(y, yn)
    R = rng.standard_normal(x.shape)
    dx = L.relu_backward(R, cache)[0]
    np.testing.assert_array_equal(dx, L.relu_backward_naive(R, cache_n)[0])
    assert dx[0, 0] == 0.0
    x[0, 0] = 0.5  # away from the kink for the finite differences
    dx = L.relu_backward(R, L.relu_forward(x)[1])[0]
    assert_grad("dx", dx, numerical_grad(lambda: float(np.sum(L.relu_forward(x)[0] * R)), x))


# --- fused conv + max-pool --------------------------------------------------------------------
fused_case = st.fixed_dictionaries(dict(
    B=st.integers(1, 3), C=st.integers(1, 2), H=st.integers(3, 9), W=st.integers(3, 9),
    F=st.integers(1, 3), stride=st.integers(1, 2), pad=st.integers(0, 1),
    seed=st.integers(0, 2**31), zeros=st.booleans()))


@SETTINGS
@given(fused_case.filter(lambda c: (min(c["H"], c["W"]) + 2 * c["pad"] - 3) // c["stride"] >= 1))
def test_fused_conv_pool_equals_conv_then_pool(c):
    rng = np.random.default_rng(c["seed"])
    x = rng.standard_normal((c["B"], c["C"], c["H"], c["W"]))
    if c["zeros"]:
        x[:, :, : c["H"] // 2] = 0.0  # black regions, as in the nav images: tied windows
    w = rng.standard_normal((c["F"], c["C"], 3, 3))
    b = rng.standard_normal(c["F"])
    y1, c1 = L.conv2d_forward(x, w, b, c["stride"], c["pad"])
    y2, c2 = L.maxpool2x2_forward(y1)
    yf, cf = conv_pool_forward(x, w, b, c["stride"], c["pad"])
    np.testing.assert_allclose(yf, y2, rtol=0, atol=1e-12)
    R = rng.standard_normal(y2.shape)
    _, g = L.conv2d_backward(L.maxpool2x2_backward(R, c2)[0], c1)
    dx, gf = conv_pool_backward(R, cf)
    assert dx is None
    np.testing.assert_allclose(gf["w"], g["w"], rtol=0, atol=1e-11)
    np.testing.assert_allclose(gf["b"], g["b"], rtol=0, atol=1e-12)


@pytest.mark.parametrize("B", [1, 2, 5])
def test_outer_sum_is_a_transpose_matmul(B):
    rng = np.random.default_rng(B)
    a, b = rng.standard_normal((4, B)), rng.standard_normal((7, B))
    np.testing.assert_allclose(outer_sum(a, b), a @ b.T, rtol=0, atol=1e-13)


@pytest.mark.parametrize("top, bottom", [([1.0, 1.0], [0.0, 0.0]),   # tie within the top row
                                         ([1.0, 0.0], [1.0, 0.0])])  # tie between the rows
def test_fused_ties_go_to_the_first_window_position(top, bottom):
    """A tie between windows that read different pixels: only the first may get the gradient.

    With the centre tap alone non-zero, the four conv outputs of the 2x2 window are the
    four pixels x[1:3, 1:3]; two of them are 1. The corner pixel 5 is seen only by
    output (0,0), through tap (0,0), so dL/dw[0,0] tells which output took the gradient.
    """
    xp = np.zeros((1, 1, 4, 4))
    xp[0, 0, 1:3, 1:3] = [top, bottom]
    xp[0, 0, 0, 0] = 5.0
    w = np.zeros((1, 1, 3, 3))
    w[0, 0, 1, 1] = 1.0
    y, cache = conv_pool_forward(xp, w, np.zeros(1), 1, 0)
    y_ref, c1 = L.conv2d_forward(xp, w, np.zeros(1), 1, 0)
    _, c2 = L.maxpool2x2_forward(y_ref)
    R = np.ones_like(y)
    _, g_ref = L.conv2d_backward(L.maxpool2x2_backward(R, c2)[0], c1)
    _, g = conv_pool_backward(R, cache)
    assert y[0, 0, 0, 0] == 1.0 and g_ref["w"][0, 0, 0, 0] == 5.0
    np.testing.assert_array_equal(g["w"], g_ref["w"])
