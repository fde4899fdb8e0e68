"""QNetwork (Sec. 3.1) and its TD loss (Eq. 1); Q_theta.UPDATE (refdop/nn/train.py).

Gradient checks are central differences in float64; the fused fast path is compared
with the network composed from the reference layers.
"""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from refdop.agent.dataset import Dataset
from refdop.errors import NumericalError, RefdopError
from refdop.nn import Adam, QNetwork
from refdop.nn import qnet as qnet_module
from refdop.nn.batch import Batch
from refdop.nn.qnet import l2_td_loss, reference_backward, reference_forward
from refdop.nn.train import check_finite, q_update

SETTINGS = settings(max_examples=10, deadline=None, derandomize=True)


def rel_error(mine, theirs) -> float:
    den = np.linalg.norm(mine) + np.linalg.norm(theirs)
    return float(np.linalg.norm(mine - theirs) / den) if den > 0 else 0.0


def make_batch(rng, obs_shape, B, n_actions, p_terminal=0.3, dtype=np.float64):
    return Batch(obs=rng.random((B, *obs_shape)).astype(dtype),
                 actions=rng.integers(0, n_actions, B), rewards=rng.random(B),
                 next_obs=rng.random((B, *obs_shape)).astype(dtype),
                 terminals=rng.random(B) < p_terminal)


net_case = st.fixed_dictionaries(dict(
    C=st.integers(1, 2), H=st.integers(3, 8), W=st.integers(3, 8), F=st.integers(1, 3),
    hidden=st.integers(1, 5), A=st.integers(1, 4), B=st.integers(1, 4),
    stride=st.integers(1, 2), seed=st.integers(0, 2**31),
    terminal=st.sampled_from(["absorbing", "mask"]), gamma=st.floats(0.0, 0.99)))


#: realistic cases next to hypothesis's (which favours tiny ones): stride 1 and 2, odd sizes
BIG = [dict(C=1, H=8, W=8, F=3, hidden=5, A=4, B=4, stride=1, seed=1, terminal="absorbing",
            gamma=0.8),
       dict(C=2, H=9, W=7, F=2, hidden=4, A=3, B=3, stride=2, seed=2, terminal="mask",
            gamma=0.5)]


def with_big_examples(test):
    for case in BIG:
        test = example(case)(test)
    return test


def _net(c, dtype=np.float64):
    ok = (min(c["H"], c["W"]) - 1) // c["stride"] + 1 >= 2
    if not ok:
        return None
    return QNetwork(obs_shape=(c["C"], c["H"], c["W"]), n_actions=c["A"], conv_filters=c["F"],
                    hidden=c["hidden"], dtype=dtype, rng=np.random.default_rng(c["seed"]),
                    conv_stride=c["stride"])


# --- architecture and initialisation ---------------------------------------------------------
def test_paper_size_network_has_139341_parameters():
    net = QNetwork(obs_shape=(1, 32, 32), n_actions=125, rng=np.random.default_rng(0))
    assert net.n_params == 139_341
    assert {k: v.shape for k, v in net.params.items()} == {
        "conv.w": (8, 1, 3, 3), "conv.b": (8,), "fc1.w": (64, 2048), "fc1.b": (64,),
        "fc2.w": (125, 64), "fc2.b": (125,)}
    big = QNetwork(obs_shape=(1, 64, 64), n_actions=125, rng=np.random.default_rng(0))
    assert big.conv_stride == 2 and big.n_params == 139_341
    assert QNetwork(obs_shape=(1, 64, 64), n_actions=125, rng=np.random.default_rng(0),
                    conv_stride=1).params["fc1.w"].shape == (64, 8 * 32 * 32)


def test_init_is_seeded_he_and_biases_zero():
    a = QNetwork(obs_shape=(1, 32, 32), n_actions=125, rng=np.random.default_rng(7))
    b = QNetwork(obs_shape=(1, 32, 32), n_actions=125, rng=np.random.default_rng(7))
    c = QNetwork(obs_shape=(1, 32, 32), n_actions=125, rng=np.random.default_rng(8))
    for k in a.params:
        np.testing.assert_array_equal(a.params[k], b.params[k])
    assert not np.array_equal(a.params["fc1.w"], c.params["fc1.w"])
    assert abs(a.params["fc1.w"].std() / np.sqrt(2 / 2048) - 1) < 0.02  # He, ReLU layer
    assert abs(a.params["fc2.w"].std() / np.sqrt(1 / 64) - 1) < 0.05  # LeCun, linear output
    assert all(not a.params[k].any() for k in ("conv.b", "fc1.b", "fc2.b"))
    f64 = QNetwork(obs_shape=(1, 32, 32), n_actions=125, rng=np.random.default_rng(7),
                   dtype=np.float64)
    np.testing.assert_array_equal(f64.params["fc1.w"].astype(np.float32), a.params["fc1.w"])


def test_float32_end_to_end():
    rng = np.random.default_rng(0)
    net = QNetwork(obs_shape=(1, 32, 32), n_actions=5, rng=rng)
    batch = make_batch(rng, (1, 32, 32), 6, 5, dtype=np.float32)
    assert net.q_values(batch.obs).dtype == np.float32
    assert all(p.dtype == np.float32 for p in net.params.values())
    loss, grads = net.td_loss_and_grads(batch, 0.8)
    assert isinstance(loss, float) and all(g.dtype == np.float32 for g in grads.values())
    assert net.td_targets(batch, 0.8).dtype == np.float64
    Adam(net.params, lr=1e-3).step(grads)
    assert all(p.dtype == np.float32 for p in net.params.values())


def test_copy_is_independent():
    rng = np.random.default_rng(0)
    net = QNetwork(obs_shape=(1, 8, 8), n_actions=3, rng=rng)
    twin = net.copy()
    x = rng.random((2, 1, 8, 8)).astype(np.float32)
    np.testing.assert_array_equal(net.q_values(x), twin.q_values(x))
    twin.params["fc2.b"] += 1.0
    assert not np.array_equal(net.q_values(x), twin.q_values(x))
    assert all(not np.shares_memory(net.params[k], twin.params[k]) for k in net.params)


# --- the fast path against the reference layers ----------------------------------------------
@SETTINGS
@with_big_examples
@given(net_case)
def test_fused_network_equals_reference_layers(c):
    net = _net(c)
    if net is None:
        return
    rng = np.random.default_rng(c["seed"] + 1)
    batch = make_batch(rng, net.obs_shape, c["B"], c["A"])
    q_ref, cache = reference_forward(net.params, batch.obs, net.conv_stride)
    np.testing.assert_allclose(net.q_values(batch.obs), q_ref, rtol=0, atol=1e-12)
    loss, grads = net.td_loss_and_grads(batch, c["gamma"], c["terminal"])
    ref_loss, dq = l2_td_loss(q_ref, batch.actions, net.td_targets(batch, c["gamma"],
                                                                   c["terminal"]))
    ref = reference_backward(dq, cache)
    assert abs(loss - ref_loss) <= 1e-12 * max(1.0, abs(ref_loss))
    for k in grads:
        np.testing.assert_allclose(grads[k], ref[k], rtol=0, atol=1e-11, err_msg=k)


def test_q_values_chunks_large_batches(monkeypatch):
    rng = np.random.default_rng(3)
    net = QNetwork(obs_shape=(1, 6, 6), n_actions=4, rng=rng, dtype=np.float64)
    x = rng.random((11, 1, 6, 6))
    whole = net.q_values(x)
    monkeypatch.setattr(qnet_module, "INFER_CHUNK", 3)
    # bit for bit: a row of Q does not depend on its batch (refdop/nn/kernel.py)
    np.testing.assert_array_equal(net.q_values(x), whole)
    np.testing.assert_allclose(whole, reference_forward(net.params, x, 1)[0], rtol=0, atol=1e-12)
    assert net.q_values(np.empty((0, 1, 6, 6))).shape == (0, 4)


def test_buffers_survive_batch_size_changes():
    rng = np.random.default_rng(4)
    net = QNetwork(obs_shape=(1, 8, 8), n_actions=3, rng=rng, dtype=np.float64)
    for B in (5, 1, 9, 2):
        x = rng.random((B, 1, 8, 8))
        np.testing.assert_allclose(net.q_values(x), reference_forward(net.params, x, 1)[0],
                                   rtol=0, atol=1e-12)


# --- Eq. 1: gradients and targets --------------------------------------------------------------
@SETTINGS
@with_big_examples
@given(net_case)
def test_td_loss_gradcheck(c):
    net = _net(c)
    if net is None:
        return
    batch = make_batch(np.random.default_rng(c["seed"] + 2), net.obs_shape, c["B"], c["A"])
    frozen = net.copy()  # fixed targets: the loss is a function of net.params only
    loss, grads = net.td_loss_and_grads(batch, c["gamma"], c["terminal"], target_net=frozen)
    for name, p in net.params.items():
        num = np.zeros_like(p)
        flat, nflat = p.reshape(-1), num.reshape(-1)
        for i in range(flat.size):
            old = flat[i]
            flat[i] = old + 1e-6
            fp = net.td_loss_and_grads(batch, c["gamma"], c["terminal"], frozen)[0]
            flat[i] = old - 1e-6
            fm = net.td_loss_and_grads(batch, c["gamma"], c["terminal"], frozen)[0]
            flat[i] = old
            nflat[i] = (fp - fm) / 2e-6
        err = rel_error(grads[name], num)
        assert err < 1e-6, f"{name}: relative error {err:.2e}\nmine {grads[name]}\nfd {num}"


@SETTINGS
@with_big_examples
@given(net_case)
def test_td_targets_match_the_formula(c):
    net = _net(c)
    if net is None:
        return
    rng = np.random.default_rng(c["seed"] + 3)
    batch = make_batch(rng, net.obs_shape, c["B"], c["A"], p_terminal=0.5)
    other = QNetwork(obs_shape=net.obs_shape, n_actions=c["A"], conv_filters=c["F"],
                     hidden=c["hidden"], dtype=np.float64, rng=rng, conv_stride=c["stride"])
    g = c["gamma"]
    for qt_net, target in ((net, None), (other, other)):
        qt = reference_forward(qt_net.params, batch.next_obs, c["stride"])[0]
        expected = []
        for b in range(c["B"]):
            if not batch.terminals[b]:
                expected.append(batch.rewards[b] + g * qt[b].max())
            elif c["terminal"] == "absorbing":
                expected.append(batch.rewards[b] / (1 - g))
            else:
                expected.append(batch.rewards[b])
        y = net.td_targets(batch, g, c["terminal"], target_net=target)
        np.testing.assert_allclose(y, expected, rtol=1e-12, atol=1e-12)


def test_no_gradient_through_the_target():
    """Self-targets give exactly the gradient of frozen targets at the same parameters."""
    rng = np.random.default_rng(5)
    net = QNetwork(obs_shape=(1, 8, 8), n_actions=4, rng=rng, dtype=np.float64)
    batch = make_batch(rng, (1, 8, 8), 6, 4, p_terminal=0.0)
    loss, grads = net.td_loss_and_grads(batch, 0.9)
    loss_f, grads_f = net.td_loss_and_grads(batch, 0.9, target_net=net.copy())
    assert loss == loss_f
    for k in grads:
        np.testing.assert_array_equal(grads[k], grads_f[k])


def test_l2_td_loss_on_paper():
    q = np.array([[1.0, 2.0], [0.0, 4.0]])
    loss, dq = l2_td_loss(q, np.array([1, 0]), np.array([1.0, 1.0]))
    assert loss == pytest.approx((1.0 + 1.0) / 4)  # 1/(2B) ((2-1)^2 + (0-1)^2)
    np.testing.assert_array_equal(dq, [[0.0, 0.5], [-0.5, 0.0]])


def test_bad_inputs_raise_one_line_errors():
    rng = np.random.default_rng(0)
    net = QNetwork(obs_shape=(1, 8, 8), n_actions=3, rng=rng)
    good = make_batch(rng, (1, 8, 8), 2, 3, dtype=np.float32)
    cases = [
        lambda: net.q_values(np.zeros((2, 1, 8, 7), np.float32)),
        lambda: net.q_values(np.zeros((1, 8, 8), np.float32)),
        lambda: net.q_values(np.zeros((2, 1, 8, 8), np.uint8)),
        lambda: net.td_loss_and_grads(good, 1.0),
        lambda: net.td_loss_and_grads(good, 0.8, terminal="zero"),
        lambda: net.td_loss_and_grads(Batch(good.obs, np.array([0, 3]), good.rewards,
                                            good.next_obs, good.terminals), 0.8),
        lambda: net.td_loss_and_grads(Batch(good.obs[:0], good.actions[:0], good.rewards[:0],
                                            good.next_obs[:0], good.terminals[:0]), 0.8),
        lambda: QNetwork(obs_shape=(1, 8, 8), n_actions=0, rng=rng),
        lambda: QNetwork(obs_shape=(1, 8, 8), n_actions=3, rng=None),
        lambda: QNetwork(obs_shape=(1, 8, 8), n_actions=3, rng=rng, dtype=np.int32),
        lambda: QNetwork(obs_shape=(1, 1, 8), n_actions=3, rng=rng),
        lambda: net.td_targets(good, 0.8, target_net=QNetwork(obs_shape=(1, 8, 8), n_actions=4,
                                                              rng=rng)),
    ]
    for case in cases:
        with pytest.raises(RefdopError) as e:
            case()
        assert "\n" not in str(e.value)


# --- Q_theta.UPDATE --------------------------------------------------------------------------
def _table_dataset(rng, n_images=50, n_actions=5, side=16):
    """Every (image, action) pair once, terminal, with reward = a fixed random Q-table entry."""
    images = rng.integers(0, 256, (n_images, 1, side, side), dtype=np.uint8)
    table = rng.random((n_images, n_actions))
    ds = Dataset((1, side, side), (1,), np.int64)
    idx = np.repeat(np.arange(n_images), n_actions)
    acts = np.tile(np.arange(n_actions), n_images)
    ds.add_batch(idx[:, None], images[idx], acts, table[idx, acts], idx[:, None], images[idx],
                 np.ones(len(idx), bool))
    return ds, images, table


def test_learning_fits_a_random_q_table():
    """With terminal='mask' and every s' terminal, y = r: plain regression onto the table."""
    rng = np.random.default_rng(11)
    ds, images, table = _table_dataset(rng)
    net = QNetwork(obs_shape=(1, 16, 16), n_actions=5, rng=rng)
    opt = Adam(net.params, lr=1e-3)
    start, _ = net.td_loss_and_grads(ds.all(), 0.8, "mask")
    first = q_update(net, opt, ds, gamma=0.8, batch_size=50, passes=1, rng=rng,
                     terminal="mask", iteration=1)
    assert first["steps"] == 5 and first["transitions"] == 250
    stats = q_update(net, opt, ds, gamma=0.8, batch_size=50, passes=80, rng=rng,
                     terminal="mask", iteration=2)
    assert stats["steps"] == 400
    final, _ = net.td_loss_and_grads(ds.all(), 0.8, "mask")
    q = net.q_values(images.astype(np.float32) / np.float32(255))
    assert start > 0.1 and final < 1e-3, (start, final)
    assert np.abs(q - table).max() < 0.15


def test_nan_loss_raises_numerical_error_naming_the_iteration():
    rng = np.random.default_rng(12)
    ds, _, _ = _table_dataset(rng, n_images=4)
    net = QNetwork(obs_shape=(1, 16, 16), n_actions=5, rng=rng)
    net.params["fc2.b"][2] = np.nan
    opt = Adam(net.params, lr=1e-3)
    before = net.params["fc1.w"].copy()
    with pytest.raises(NumericalError, match=r"^Q update diverged at iteration 3, step 1: "
                                             r"loss is nan \(try a smaller lr\)$"):
        q_update(net, opt, ds, gamma=0.8, batch_size=8, passes=1, rng=rng, iteration=3)
    np.testing.assert_array_equal(net.params["fc1.w"], before)  # the step was not taken


def test_overflowing_gradient_raises_numerical_error():
    rng = np.random.default_rng(13)
    ds = Dataset((1, 32, 32), (1,), np.int64)
    img = rng.integers(0, 256, (4, 1, 32, 32), dtype=np.uint8)
    zeros = np.zeros((4, 1), np.int64)
    ds.add_batch(zeros, img, np.arange(4), np.full(4, 1e30), zeros, img, np.ones(4, bool))
    net = QNetwork(obs_shape=(1, 32, 32), n_actions=5, rng=rng)
    with pytest.raises(NumericalError, match=r"iteration 7, step 1: gradient of .* inf"):
        q_update(net, Adam(net.params, lr=1e-3), ds, gamma=0.8, batch_size=4, passes=1,
                 rng=rng, terminal="mask", iteration=7)


def test_check_finite_names_the_gradient():
    good = {"a": np.ones(3, np.float32)}
    check_finite(1.0, good, 1, 1)
    with pytest.raises(NumericalError, match="iteration 2, step 5: gradient of b"):
        check_finite(1.0, {**good, "b": np.array([0.0, np.inf])}, 2, 5)
    with pytest.raises(NumericalError, match="iteration 2, step 6: loss is inf"):
        check_finite(float("inf"), good, 2, 6)


def test_q_update_refuses_a_foreign_optimiser_and_empty_data():
    rng = np.random.default_rng(14)
    ds, _, _ = _table_dataset(rng, n_images=2)
    net = QNetwork(obs_shape=(1, 16, 16), n_actions=5, rng=rng)
    with pytest.raises(RefdopError, match="net.params"):
        q_update(net, Adam(net.copy().params, lr=1e-3), ds, gamma=0.8, batch_size=4, passes=1,
                 rng=rng, iteration=1)
    with pytest.raises(RefdopError, match="empty"):
        q_update(net, Adam(net.params, lr=1e-3), Dataset((1, 16, 16), (1,), np.int64),
                 gamma=0.8, batch_size=4, passes=1, rng=rng, iteration=1)
