"""Adam (Kingma & Ba 2015, Algorithm 1), checked on paper; the torch trajectory is in
test_torch_crosscheck.py."""

import math

import numpy as np
import pytest

from refdop.errors import RefdopError
from refdop.nn import Adam


def test_first_step_is_minus_lr_sign_g():
    """t = 1: m_hat = g, v_hat = g^2, so the step is -lr g / (|g| + eps) = -lr sign(g)."""
    rng = np.random.default_rng(0)
    theta0 = rng.standard_normal(50)
    g = rng.uniform(0.5, 2.0, 50) * rng.choice([-1.0, 1.0], 50)
    g[:3] = 0.0  # sign(0) = 0: no move
    params = {"w": theta0.copy()}
    Adam(params, lr=0.15).step({"w": g})
    np.testing.assert_allclose(params["w"] - theta0, -0.15 * np.sign(g), rtol=0, atol=1e-8)
    np.testing.assert_array_equal(params["w"][:3], theta0[:3])


def test_two_steps_by_hand():
    b1, b2, lr, eps = 0.9, 0.999, 0.1, 1e-8
    g1, g2 = 2.0, -1.0
    m1, v1 = (1 - b1) * g1, (1 - b2) * g1**2
    th1 = 1.0 - lr * (m1 / (1 - b1)) / (math.sqrt(v1 / (1 - b2)) + eps)
    m2, v2 = b1 * m1 + (1 - b1) * g2, b2 * v1 + (1 - b2) * g2**2
    th2 = th1 - lr * (m2 / (1 - b1**2)) / (math.sqrt(v2 / (1 - b2**2)) + eps)
    params = {"w": np.array([1.0])}
    opt = Adam(params, lr=lr, beta1=b1, beta2=b2, eps=eps)
    opt.step({"w": np.array([g1])})
    assert params["w"][0] == pytest.approx(th1, rel=1e-14)
    opt.step({"w": np.array([g2])})
    assert params["w"][0] == pytest.approx(th2, rel=1e-14)
    assert opt.t == 2 and opt.m["w"][0] == pytest.approx(m2) and opt.v["w"][0] == pytest.approx(v2)


def test_updates_in_place_and_keeps_dtype():
    w = np.ones((3, 4), np.float32)
    params = {"w": w, "b": np.zeros(4, np.float32)}
    opt = Adam(params, lr=1e-3)
    opt.step({"w": np.full((3, 4), 0.5, np.float32), "b": np.ones(4, np.float32)})
    assert params["w"] is w and w.dtype == np.float32 and (w < 1).all()
    assert params["b"].dtype == np.float32 and (params["b"] < 0).all()


def test_grad_clip_scales_the_global_norm():
    g = {"a": np.array([3.0, 0.0]), "b": np.array([[4.0]])}  # ||g|| = 5
    params = {"a": np.zeros(2), "b": np.zeros((1, 1))}
    clipped = Adam(params, lr=1e-3, grad_clip=1.0)
    assert clipped.global_norm(g) == 5.0
    clipped.step(g)
    np.testing.assert_allclose(clipped.m["a"], [0.1 * 3.0 / 5.0, 0.0], rtol=1e-15)
    np.testing.assert_allclose(clipped.v["b"], [[0.001 * (4.0 / 5.0) ** 2]], rtol=1e-15)
    loose = Adam({"a": np.zeros(2), "b": np.zeros((1, 1))}, lr=1e-3, grad_clip=10.0)
    loose.step(g)
    np.testing.assert_allclose(loose.m["a"], [0.3, 0.0], rtol=1e-15)  # below the clip: as is
    off = Adam({"a": np.zeros(2), "b": np.zeros((1, 1))}, lr=1e-3)
    off.step(g)
    np.testing.assert_allclose(off.m["a"], [0.3, 0.0], rtol=1e-15)


@pytest.mark.parametrize("kwargs", [dict(lr=0.0), dict(lr=-1.0), dict(lr=float("nan")),
                                    dict(lr=1e-3, beta1=1.0), dict(lr=1e-3, beta2=-0.1),
                                    dict(lr=1e-3, eps=0.0), dict(lr=1e-3, grad_clip=-1.0),
                                    dict(lr=True)])
def test_bad_hyperparameters_raise(kwargs):
    with pytest.raises(RefdopError) as e:
        Adam({"w": np.zeros(2)}, **kwargs)
    assert "\n" not in str(e.value) and "must be a number" in str(e.value)


def test_bad_grads_raise():
    opt = Adam({"w": np.zeros(2)}, lr=1e-3)
    with pytest.raises(RefdopError, match="keys"):
        opt.step({"v": np.zeros(2)})
    with pytest.raises(RefdopError, match=r"grad w has shape \(3,\), expected \(2,\)"):
        opt.step({"w": np.zeros(3)})
    with pytest.raises(RefdopError, match="params"):
        Adam({}, lr=1e-3)
    assert opt.t == 0
