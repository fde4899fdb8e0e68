"""PyTorch as the independent oracle: layers, the whole network and Adam, in float64.

torch is a test-only dependency; refdop never imports it. Same weights in both,
outputs and every gradient must agree to 1e-10; Adam's parameter trajectory to 1e-12.
"""

import numpy as np
import pytest

from refdop.nn import Adam, QNetwork
from refdop.nn import layers as L
from refdop.nn.batch import Batch
from refdop.nn.fused import conv_pool_backward, conv_pool_forward

torch = pytest.importorskip("torch")
F = torch.nn.functional

torch.set_default_dtype(torch.float64)
ATOL = 1e-10


def T(a, grad=False):
    return torch.tensor(np.asarray(a), dtype=torch.float64, requires_grad=grad)


def close(mine, theirs, what, atol=ATOL):
    theirs = theirs.detach().numpy()
    err = np.abs(mine - theirs).max() if mine.size else 0.0
    assert mine.shape == theirs.shape and err <= atol, \
        f"{what}: max |mine - torch| = {err:.2e}\nmine:\n{mine}\ntorch:\n{theirs}"


@pytest.mark.parametrize("B, C, H, W, Fo, k, stride, pad", [
    (2, 1, 8, 8, 3, 3, 1, 1), (1, 2, 7, 9, 2, 3, 2, 1), (3, 3, 5, 6, 4, 2, 1, 0),
    (2, 1, 64, 64, 8, 3, 2, 1)])
def test_conv2d_matches_torch(B, C, H, W, Fo, k, stride, pad):
    rng = np.random.default_rng(B + C + H)
    x, w, b = (rng.standard_normal((B, C, H, W)), rng.standard_normal((Fo, C, k, k)),
               rng.standard_normal(Fo))
    y, cache = L.conv2d_forward(x, w, b, stride, pad)
    tx, tw, tb = T(x, True), T(w, True), T(b, True)
    ty = F.conv2d(tx, tw, tb, stride=stride, padding=pad)
    close(y, ty, "conv2d y")
    R = rng.standard_normal(y.shape)
    (ty * T(R)).sum().backward()
    dx, g = L.conv2d_backward(R, cache)
    close(dx, tx.grad, "conv2d dx")
    close(g["w"], tw.grad, "conv2d dw")
    close(g["b"], tb.grad, "conv2d db")


@pytest.mark.parametrize("shape, ties", [((2, 3, 6, 6), False), ((1, 2, 7, 5), False),
                                         ((2, 2, 6, 8), True)])
def test_maxpool_matches_torch_including_ties(shape, ties):
    rng = np.random.default_rng(sum(shape))
    x = rng.integers(0, 2, shape).astype(float) if ties else rng.standard_normal(shape)
    y, cache = L.maxpool2x2_forward(x)
    tx = T(x, True)
    ty = F.max_pool2d(tx, 2)
    close(y, ty, "maxpool y")
    R = rng.standard_normal(y.shape)
    (ty * T(R)).sum().backward()
    close(L.maxpool2x2_backward(R, cache)[0], tx.grad, "maxpool dx")


def test_dense_and_relu_match_torch():
    rng = np.random.default_rng(0)
    x, w, b = rng.standard_normal((5, 7)), rng.standard_normal((3, 7)), rng.standard_normal(3)
    x[0, :3] = 0.0
    tx, tw, tb = T(x, True), T(w, True), T(b, True)
    ty = F.relu(F.linear(tx, tw, tb))
    h, c1 = L.dense_forward(x, w, b)
    y, c2 = L.relu_forward(h)
    close(y, ty, "dense+relu y")
    R = rng.standard_normal(y.shape)
    (ty * T(R)).sum().backward()
    dx, g = L.dense_backward(L.relu_backward(R, c2)[0], c1)
    close(dx, tx.grad, "dense dx")
    close(g["w"], tw.grad, "dense dw")
    close(g["b"], tb.grad, "dense db")


@pytest.mark.parametrize("stride, H", [(1, 32), (2, 64), (1, 9)])
def test_fused_conv_pool_matches_torch(stride, H):
    rng = np.random.default_rng(H)
    x = rng.standard_normal((2, 1, H, H))
    x[:, :, : H // 3] = 0.0  # black background: tied pooling windows
    w, b = rng.standard_normal((8, 1, 3, 3)), rng.standard_normal(8)
    y, cache = conv_pool_forward(x, w, b, stride, 1)
    tw, tb = T(w, True), T(b, True)
    ty = F.max_pool2d(F.conv2d(T(x), tw, tb, stride=stride, padding=1), 2)
    close(y, ty, "conv+pool y")
    R = rng.standard_normal(y.shape)
    (ty * T(R)).sum().backward()
    _, g = conv_pool_backward(R, cache)
    close(g["w"], tw.grad, "conv+pool dw")
    close(g["b"], tb.grad, "conv+pool db")


def torch_twin(net: QNetwork) -> torch.nn.Sequential:
    C, H, W = net.obs_shape
    fc1_in = net.params["fc1.w"].shape[1]
    model = torch.nn.Sequential(
        torch.nn.Conv2d(C, net.conv_filters, 3, stride=net.conv_stride, padding=1),
        torch.nn.MaxPool2d(2), torch.nn.Flatten(), torch.nn.Linear(fc1_in, net.hidden),
        torch.nn.ReLU(), torch.nn.Linear(net.hidden, net.n_actions))
    with torch.no_grad():
        for (name, p), tp in zip(net.params.items(), model.parameters(), strict=True):
            assert tuple(tp.shape) == p.shape, name
            tp.copy_(T(p))
    return model


@pytest.mark.parametrize("shape, terminal", [((1, 32, 32), "absorbing"), ((1, 32, 32), "mask"),
                                             ((1, 64, 64), "absorbing"), ((2, 11, 9), "mask")])
def test_network_forward_and_td_gradients_match_torch(shape, terminal):
    rng = np.random.default_rng(len(terminal) + shape[1])
    net = QNetwork(obs_shape=shape, n_actions=125, dtype=np.float64, rng=rng)
    B, gamma = 16, 0.8
    obs = rng.integers(0, 256, (B, *shape)).astype(np.float64) / 255
    obs[:, :, : shape[1] // 2] = 0.0
    batch = Batch(obs=obs, actions=rng.integers(0, 125, B), rewards=rng.random(B),
                  next_obs=rng.random((B, *shape)), terminals=rng.random(B) < 0.4)
    model = torch_twin(net)
    close(net.q_values(obs), model(T(obs)), "Q(s, .)")

    with torch.no_grad():  # the target, a constant
        best = model(T(batch.next_obs)).max(dim=1).values
        r = T(batch.rewards)
        at_goal = r / (1 - gamma) if terminal == "absorbing" else r
        y = torch.where(torch.from_numpy(batch.terminals), at_goal, r + gamma * best)
    q = model(T(obs)).gather(1, torch.from_numpy(batch.actions)[:, None]).squeeze(1)
    loss = 0.5 * ((q - y) ** 2).mean()
    loss.backward()
    mine, grads = net.td_loss_and_grads(batch, gamma, terminal)
    close(net.td_targets(batch, gamma, terminal), y, "TD targets")
    assert abs(mine - loss.item()) <= ATOL
    for (name, g), tp in zip(grads.items(), model.parameters(), strict=True):
        close(g, tp.grad, f"dL/d{name}")


@pytest.mark.benchmark
@pytest.mark.parametrize("kwargs", [dict(lr=0.15), dict(lr=1e-3, beta1=0.5, beta2=0.9, eps=1e-6)])
def test_adam_trajectory_matches_torch(kwargs):
    rng = np.random.default_rng(0)
    params = {"w": rng.standard_normal((4, 5)), "b": rng.standard_normal(5)}
    tparams = [T(params["w"], True), T(params["b"], True)]
    opt = Adam(params, **kwargs)
    topt = torch.optim.Adam(tparams, lr=kwargs["lr"], eps=kwargs.get("eps", 1e-8),
                            betas=(kwargs.get("beta1", 0.9), kwargs.get("beta2", 0.999)))
    for step in range(20):
        g = {"w": rng.standard_normal((4, 5)), "b": rng.standard_normal(5) * 10.0 ** -step}
        opt.step(g)
        for tp, name in zip(tparams, ("w", "b"), strict=True):
            tp.grad = T(g[name])
        topt.step()
        for tp, name in zip(tparams, ("w", "b"), strict=True):
            close(params[name], tp, f"Adam {name} after step {step + 1}", atol=1e-12)
