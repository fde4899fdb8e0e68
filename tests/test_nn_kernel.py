"""The Numba kernels of the Q-network (refdop/nn/kernel.py, kernel_grad.py) and Adam's flat
step against the float64 reference layers and the NumPy Adam, on the shapes refdop runs.

Shapes: nav 3x16x16 (A = 125), fetch 3x32x32 (A = 10), handover 3x32x32 (A = 25), a
stride-2 64x64 image, and odd ones (3x12x20, hidden 5, 3 filters, batches 1, 7, 33).
Tolerances: float64 as tests/test_qnet.py (1e-12 on Q and the loss, 1e-11 on gradients);
float32 as the oracle's float32 networks (refdop/oracle/cases_nn.py: |d| <= 2e-5 + 2e-4 |x|
on Q and the loss, 2e-5 + 2e-3 |x| on gradients).
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from refdop.nn import Adam, QNetwork
from refdop.nn import kernel as K
from refdop.nn.adam import FlatArrays
from refdop.nn.qnet import l2_td_loss, reference_backward, reference_forward

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOL = {np.float64: dict(q=(1e-12, 0.0), grad=(1e-11, 0.0)),
       np.float32: dict(q=(2e-5, 2e-4), grad=(2e-5, 2e-3))}
#: (obs_shape, A, filters, hidden, stride): the tasks' networks and odd ones
NETS = {"nav": ((3, 16, 16), 125, 8, 64, 1), "fetch": ((3, 32, 32), 10, 8, 64, 1),
        "handover": ((3, 32, 32), 25, 8, 64, 1), "stride2": ((1, 64, 64), 6, 4, 16, 2),
        "odd": ((3, 12, 20), 7, 3, 5, 1), "odd_stride2": ((2, 9, 7), 3, 2, 4, 2)}


def make_net(name, dtype, seed=0, biases=True):
    shape, A, F, hidden, stride = NETS[name]
    rng = np.random.default_rng(seed)
    net = QNetwork(obs_shape=shape, n_actions=A, conv_filters=F, hidden=hidden, dtype=dtype,
                   rng=rng, conv_stride=stride)
    if biases:  # He init leaves them 0: make them count
        for k in ("conv.b", "fc1.b", "fc2.b"):
            net.params[k][...] = 0.1 * rng.standard_normal(net.params[k].shape)
    return net


def images(shape, B, seed, dtype=np.float32):
    """Images like the simulators': u8 / 255, a black top half (tied pooling windows)."""
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 256, (B, *shape)).astype(np.float32) / np.float32(255)
    x[:, :, : shape[1] // 2] = 0.0
    return x.astype(dtype)


def reference(net, x, actions, y):
    """Q, the loss and every gradient from the float64 reference layers."""
    p64 = {k: v.astype(np.float64) for k, v in net.params.items()}
    q, cache = reference_forward(p64, x.astype(np.float64), net.conv_stride)
    loss, dq = l2_td_loss(q, actions, y)
    return q, loss, reference_backward(dq, cache)


def assert_close(mine, ref, tol, what):
    atol, rtol = tol
    err = np.abs(mine.astype(np.float64) - ref)
    bad = err > atol + rtol * np.abs(ref)
    assert not bad.any(), (f"{what}: {bad.sum()} entries off, max |mine - ref| = {err.max():.2e}"
                           f"\nmine:\n{mine.ravel()[:8]}\nref:\n{ref.ravel()[:8]}")


# --- against the float64 reference layers ----------------------------------------------------
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("name, B", [("nav", 32), ("nav", 1), ("fetch", 7), ("handover", 33),
                                     ("stride2", 3), ("odd", 1), ("odd", 7), ("odd", 33),
                                     ("odd_stride2", 5)])
def test_loss_and_every_gradient_match_the_reference_layers(name, B, dtype):
    net = make_net(name, dtype, seed=B)
    rng = np.random.default_rng(B + 1)
    x = images(net.obs_shape, B, B + 2, dtype)
    actions, y = rng.integers(0, net.n_actions, B), rng.normal(0.5, 1.0, B)
    q_ref, loss_ref, g_ref = reference(net, x, actions, y)
    tol = TOL[dtype]
    assert_close(net.q_values(x), q_ref, tol["q"], "Q")
    loss, grads = net.loss_and_grads(x, actions, y)
    assert_close(np.array(loss), np.array(loss_ref), tol["q"], "loss")
    assert list(grads) == list(g_ref)
    for k, g in grads.items():
        assert g.dtype == dtype and g.shape == net.params[k].shape
        assert_close(g, g_ref[k], tol["grad"], f"dL/d{k}")


def _dyadic_net(relu_zero: bool, seed=0):
    """Weights and images that are small multiples of powers of two, so that every sum is
    exact in any order: the kernels must give the reference's bits, ties included.

    Images in {0, 1/2, 1} make tied 2x2 windows common. Pre-activations of fc1 are
    multiples of 1/8 plus an odd multiple of 1/16 (never 0), except, if relu_zero, unit 0,
    whose bias cancels its input on sample 0 (0 exactly).
    """
    rng = np.random.default_rng(seed)
    F, hidden, A = 2, 4, 3
    net = QNetwork(obs_shape=(1, 6, 8), n_actions=A, conv_filters=F, hidden=hidden,
                   dtype=np.float64, rng=rng)
    p = net.params
    p["conv.w"][...] = rng.integers(-2, 3, p["conv.w"].shape) / 2
    p["conv.b"][...] = rng.integers(-2, 3, F) / 4
    p["fc1.w"][...] = rng.integers(-2, 3, p["fc1.w"].shape) / 2
    p["fc1.b"][...] = (2 * rng.integers(-4, 5, hidden) + 1) / 16
    p["fc2.w"][...] = rng.integers(-4, 5, p["fc2.w"].shape) / 8
    p["fc2.b"][...] = rng.integers(-4, 5, A) / 8
    x = rng.integers(0, 3, (4, 1, 6, 8)) / 2  # B = 4: dL/dQ = (Q - y) / 4 is exact too
    if relu_zero:
        pooled = reference_forward(p, x, 1)[1][2][0]  # fc1's input (B, D)
        p["fc1.b"][0] = -(pooled[0] @ p["fc1.w"][0])
    return net, x


@pytest.mark.parametrize("relu_zero", [False, True])
def test_ties_and_relu_at_zero_follow_the_reference_bit_for_bit(relu_zero):
    """Max-pool ties go to the first maximum in row-major order; ReLU'(0) = 0."""
    from refdop.nn import layers as L

    net, x = _dyadic_net(relu_zero)
    p = net.params
    conv, _ = L.conv2d_forward(x, p["conv.w"], p["conv.b"], 1, 1)
    win = conv.reshape(4, 2, 3, 2, 4, 2).transpose(0, 1, 2, 4, 3, 5).reshape(4, 2, 3, 4, 4)
    ties = (win == win.max(axis=-1, keepdims=True)).sum(axis=-1) > 1
    assert ties.sum() >= 8  # the case is what it claims: tied windows ...
    z = reference_forward(p, x, 1)[1][2][0] @ p["fc1.w"].T + p["fc1.b"]
    assert (z[0, 0] == 0.0) == relu_zero and (z[:, 1:] != 0).all()  # ... and a 0 unit
    actions, y = np.array([0, 1, 2, 0]), np.array([0.5, -1.0, 0.25, 2.0])
    q_ref, loss_ref, g_ref = reference(net, x, actions, y)
    np.testing.assert_array_equal(net.q_values(x), q_ref)
    loss, grads = net.loss_and_grads(x, actions, y)
    assert loss == loss_ref
    for k in grads:
        np.testing.assert_array_equal(grads[k], g_ref[k], err_msg=k)


def test_nan_propagates_as_in_the_reference():
    """A nan wins its pooling window, as np.argmax and torch's max_pool2d: here it reaches
    only candidates after the first (the last image column feeds the last pooled conv
    column, dx = 1), so a pool that skipped nans would give finite Q."""
    rng = np.random.default_rng(0)
    net = QNetwork(obs_shape=(1, 6, 7), n_actions=3, conv_filters=2, hidden=4,
                   dtype=np.float64, rng=rng)
    x = rng.random((3, 1, 6, 7))
    x[1, 0, 2, 6] = np.nan
    q, q_ref = net.q_values(x), reference(net, x, np.zeros(3, int), np.zeros(3))[0]
    np.testing.assert_array_equal(np.isnan(q), np.isnan(q_ref))
    assert np.isnan(q[1]).all() and not np.isnan(q[[0, 2]]).any()


# --- batch independence and determinism --------------------------------------------------------
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("name", ["nav", "fetch", "stride2", "odd"])
def test_a_row_of_q_does_not_depend_on_its_batch(name, dtype, monkeypatch):
    """The same bits for an image alone, in any batch, at any position and chunking, and
    in the training forward (kernel.py: lanes never share a sum)."""
    from refdop.nn import qnet

    net = make_net(name, dtype)
    x = images(net.obs_shape, 40, 1, dtype)
    whole = net.q_values(x)
    alone = np.concatenate([net.q_values(x[i:i + 1]) for i in range(len(x))])
    np.testing.assert_array_equal(alone, whole)
    perm = np.random.default_rng(2).permutation(len(x))
    np.testing.assert_array_equal(net.q_values(x[perm]), whole[perm])
    for B in (2, 3, 7, 8, 33):  # both sides of kernel.SMALL_BATCH
        parts = [net.q_values(x[i:i + B]) for i in range(0, len(x), B)]
        np.testing.assert_array_equal(np.concatenate(parts), whole, err_msg=f"B={B}")
    monkeypatch.setattr(qnet, "INFER_CHUNK", 5)
    np.testing.assert_array_equal(net.q_values(x), whole)
    q_train = net._train.forward(net.params, x[:9], train=True)
    np.testing.assert_array_equal(q_train, whole[:9])
    # the loop structure the kernels pick by size: lanes or sample by sample, one conv row
    # pair a loop or all of them; the same bits every way
    for small, lanes in ((1, 1), (10**9, 10**9), (1, 10**9)):
        monkeypatch.setattr(K, "SMALL_BATCH", small)
        monkeypatch.setattr(K, "CONV_LANES", lanes)
        np.testing.assert_array_equal(net.q_values(x), whole, err_msg=f"{small}, {lanes}")


def _outputs() -> dict[str, np.ndarray]:
    """Q, loss, gradients and two Adam steps of small networks (for the subprocess tests)."""
    out = {}
    for name, B in (("odd", 3), ("odd_stride2", 2)):
        for dtype in (np.float32, np.float64):
            net = make_net(name, dtype, seed=B)
            x = images(net.obs_shape, B, B, dtype)
            rng = np.random.default_rng(B)
            actions, y = rng.integers(0, net.n_actions, B), rng.normal(0.5, 1.0, B)
            key = f"{name}.{np.dtype(dtype).name}"
            out[f"{key}.q"] = net.q_values(x)
            loss, grads = net.loss_and_grads(x, actions, y)
            out[f"{key}.loss"] = np.array(loss)
            opt = Adam(net.params, lr=1e-2)
            for _ in range(2):
                opt.step(grads)
            out.update({f"{key}.grad.{k}": g for k, g in grads.items()})
            out.update({f"{key}.theta.{k}": v.copy() for k, v in net.params.items()})
    return out


def _outputs_in_subprocess(tmp_path, **env) -> dict[str, np.ndarray]:
    path = tmp_path / "out.npz"
    code = ("import sys, numpy as np; sys.path.insert(0, sys.argv[1]); import test_nn_kernel as t;"
            " np.savez(sys.argv[2], **t._outputs())")
    subprocess.run([sys.executable, "-c", code, os.path.join(HERE, "tests"), str(path)],
                   env={**os.environ, "PYTHONPATH": HERE, **env}, check=True, timeout=300)
    with np.load(path) as f:
        return dict(f)


def test_outputs_repeat_bit_for_bit_in_this_and_another_process(tmp_path):
    first, second = _outputs(), _outputs()
    other = _outputs_in_subprocess(tmp_path)
    assert first.keys() == second.keys() == other.keys()
    for k in first:
        assert first[k].tobytes() == second[k].tobytes() == other[k].tobytes(), k


def test_the_kernels_run_as_plain_python_with_the_same_bits(tmp_path):
    """NUMBA_DISABLE_JIT=1: the very kernels run as Python, and agree bit for bit."""
    jit = _outputs()
    py = _outputs_in_subprocess(tmp_path, NUMBA_DISABLE_JIT="1")
    assert jit.keys() == py.keys()
    for k in jit:
        assert jit[k].dtype == py[k].dtype and jit[k].tobytes() == py[k].tobytes(), k


# --- Adam over one flat buffer ----------------------------------------------------------------
def _random_grads(shapes, dtype, rng, t):
    g = {k: (rng.standard_normal(s) * 10.0 ** rng.integers(-6, 3)).astype(dtype)
         for k, s in shapes.items()}
    g["conv.b"][0] = 0.0  # never a gradient: only the moments' decay moves it
    if t == 3:
        g["fc2.w"][...] *= 1e4  # a spike, above the clip
    return g


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("kwargs", [dict(lr=3e-3), dict(lr=0.15, beta1=0.5, beta2=0.75,
                                                            eps=1e-6, grad_clip=1.0)])
def test_flat_adam_step_equals_the_reference_adam_bit_for_bit(dtype, kwargs):
    """The kernel over QNetwork's one buffer == step_reference, array by array, in NumPy."""
    net = make_net("odd", dtype)
    flat = Adam(net.params, **kwargs)
    copies = {k: v.copy() for k, v in net.params.items()}  # a plain dict: no flat buffer
    ref = Adam(copies, **kwargs)
    assert flat._flat is net.params.flat and ref._flat is None
    rng = np.random.default_rng(0)
    for t in range(6):
        g = _random_grads(net.shapes, dtype, rng, t)
        g_flat = FlatArrays.tiling(np.concatenate([a.ravel() for a in g.values()]), net.shapes)
        flat.step(g_flat)
        ref.step_reference(g)
        for k in copies:
            for mine, theirs in ((net.params[k], copies[k]), (flat.m[k], ref.m[k]),
                                 (flat.v[k], ref.v[k])):
                assert mine.dtype == dtype
                np.testing.assert_array_equal(mine, theirs, err_msg=f"{k} at step {t + 1}")


def test_adam_steps_any_dict_of_arrays_like_the_reference():
    """Separate arrays (each its own kernel call), a non-contiguous one (NumPy), float64
    gradients for float32 parameters (NumPy): the reference's bits every time."""
    rng = np.random.default_rng(1)
    base = rng.standard_normal((6, 5))
    params = {"w": rng.standard_normal((4, 5)).astype(np.float32), "t": base[:, ::2].T,
              "b": rng.standard_normal(3).astype(np.float32)}
    twins = {k: v.copy() for k, v in params.items()}
    opt, ref = Adam(params, lr=1e-2), Adam(twins, lr=1e-2)
    for _ in range(3):
        g = {"w": rng.standard_normal((4, 5)).astype(np.float32),
             "t": rng.standard_normal((3, 6)), "b": rng.standard_normal(3)}
        opt.step(g)
        ref.step_reference(g)
    assert not params["t"].flags.c_contiguous and np.shares_memory(params["t"], base)
    for k in params:
        np.testing.assert_array_equal(params[k], twins[k], err_msg=k)


def test_flat_arrays_forget_their_buffer_when_an_entry_is_rebound():
    net = make_net("odd", np.float32)
    p = net.params
    assert p.flat is not None and all(np.shares_memory(v, p.flat) for v in p.values())
    opt = Adam(p, lr=1e-3)
    p["fc1.b"] += 1.0  # in place: still the buffer
    assert p.flat is opt._flat
    grads = net.loss_and_grads(images(net.obs_shape, 2, 0), np.array([0, 1]), np.zeros(2))[1]
    assert grads.flat is not None
    grads["conv.b"] = grads["conv.b"] * 2  # rebound: no longer a view of the buffer
    assert grads.flat is None
    before = {k: v.copy() for k, v in p.items()}
    ref = Adam({k: v.copy() for k, v in p.items()}, lr=1e-3)
    opt.step(grads)  # the array-by-array path, with the rebound entry
    ref.step_reference(dict(grads))
    for k in before:
        np.testing.assert_array_equal(p[k], ref.params[k], err_msg=k)
    with pytest.raises(ValueError, match="tile"):
        FlatArrays.tiling(np.zeros(5), {"a": (2, 2)})


def test_backward_needs_the_training_forward_of_its_batch():
    net = make_net("odd", np.float32)
    engine = K.KernelNet(net.obs_shape, 3, 3, 1, 1, np.float32)
    with pytest.raises(RuntimeError, match="forward"):
        engine.backward(net.params, np.zeros((2, net.n_actions), np.float32))
    engine.forward(net.params, images(net.obs_shape, 3, 0), train=True)
    with pytest.raises(RuntimeError, match="forward"):
        engine.backward(net.params, np.zeros((2, net.n_actions), np.float32))
    with pytest.raises(ValueError, match="3x3"):
        K.KernelNet(net.obs_shape, 3, 5, 1, 2, np.float32)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 8, 33])
def test_lane_sum_adds_every_lane(n):
    from refdop.nn.kernel_grad import lane_sum

    a = np.arange(1.0, n + 1) ** 2  # integers: exact in any order
    assert lane_sum(a.copy(), n) == (a.sum() if n else 0.0)
    assert json.dumps(float(lane_sum(np.ones(n), n))) == f"{float(n)}"


def test_flat_arrays_survive_pickle_and_deepcopy():
    import copy
    import pickle

    net = make_net("odd", np.float32)
    for twin in (pickle.loads(pickle.dumps(net.params)), copy.deepcopy(net.params)):
        assert isinstance(twin, FlatArrays) and twin.flat is not None
        assert not np.shares_memory(twin.flat, net.params.flat)
        for k, v in twin.items():
            assert np.shares_memory(v, twin.flat)
            np.testing.assert_array_equal(v, net.params[k])
    loose = FlatArrays(None, {"a": np.ones(2)})
    assert pickle.loads(pickle.dumps(loose)).flat is None
