"""The Q-network's layers (Sec. 3.1) as forward/backward pairs, each with a naive twin.

Sec. 3.1: "a convolutional layer, followed by a max pooling operator and two fully
connected layers, one with ReLU activations, the other linear."

Every layer is a pair of free functions, as in llm.c:

    <layer>_forward(x, params...) -> (y, cache)
    <layer>_backward(dy, cache)   -> (dx, grads)

`grads` is a dict of parameter gradients keyed "w" and "b", empty for the layers
without parameters. Next to each vectorised kernel sits `<layer>_forward_naive` /
`<layer>_backward_naive`: the same signature and result, written as loops over the
formula, for reading and for the tests (tests/test_layers.py requires them equal).

Layout: batch first, NCHW (Caffe2's and PyTorch's default). Dense weights use
PyTorch's `Linear` layout `w[out, in]`, so `y = x @ w.T + b`. The fast path that the
network actually runs is refdop/nn/fused.py; these are the readable reference.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


def _conv_out(n: int, k: int, stride: int, pad: int) -> int:
    """Output length of a convolution along one axis: floor((n + 2 pad - k) / stride) + 1."""
    return (n + 2 * pad - k) // stride + 1


def _pad(x: np.ndarray, pad: int) -> np.ndarray:
    return np.pad(x, ((0, 0), (0, 0), (pad, pad), (pad, pad)))


# --- conv2d ---------------------------------------------------------------------------------
def conv2d_forward(x: np.ndarray, w: np.ndarray, b: np.ndarray, stride: int = 1,
                   pad: int = 1) -> tuple[np.ndarray, tuple]:
    """Sec. 3.1, the convolutional layer: a cross-correlation with zero padding.

        y[n, f, i, j] = b[f] + sum_{c, u, v} w[f, c, u, v] * xp[n, c, s*i + u, s*j + v]

    where xp is x zero-padded by `pad` on each side of H and W, and s = stride.

    Parameters
    ----------
    x : ndarray, shape (B, C, H, W)
    w : ndarray, shape (F, C, k, k)
    b : ndarray, shape (F,)
    stride, pad : int
        Step between windows, zero rows/columns added on each border.

    Returns
    -------
    y : ndarray, shape (B, F, Ho, Wo), Ho = (H + 2 pad - k) // stride + 1 (Wo likewise)
    cache : tuple for `conv2d_backward`
    """
    k = w.shape[2]
    xp = _pad(x, pad)
    # win[n, c, i, j, u, v] = xp[n, c, s*i + u, s*j + v]: a view, no copy
    win = sliding_window_view(xp, (k, k), axis=(2, 3))[:, :, ::stride, ::stride]
    y = np.tensordot(win, w, axes=([1, 4, 5], [1, 2, 3]))  # (B, Ho, Wo, F)
    y = y.transpose(0, 3, 1, 2) + b[None, :, None, None]
    return np.ascontiguousarray(y), (x.shape, w, stride, pad, win)


def conv2d_backward(dy: np.ndarray, cache: tuple) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Gradients of `conv2d_forward`, given dL/dy.

        dw[f, c, u, v]  = sum_{n, i, j} dy[n, f, i, j] * xp[n, c, s*i + u, s*j + v]
        db[f]           = sum_{n, i, j} dy[n, f, i, j]
        dxp[n, c, p, q] = sum_{f, i, j, u, v : s*i+u = p, s*j+v = q} dy[n, f, i, j] * w[f, c, u, v]

    and dx is dxp without its padding.

    Parameters
    ----------
    dy : ndarray, shape (B, F, Ho, Wo)
    cache : from `conv2d_forward`

    Returns
    -------
    dx : ndarray, shape (B, C, H, W)
    grads : {"w": (F, C, k, k), "b": (F,)}
    """
    x_shape, w, s, pad, win = cache
    _, _, H, W = x_shape
    _, _, Ho, Wo = dy.shape
    k = w.shape[2]
    dw = np.tensordot(dy, win, axes=([0, 2, 3], [0, 2, 3]))  # (F, C, k, k)
    db = dy.sum(axis=(0, 2, 3))
    dxp = np.zeros((x_shape[0], x_shape[1], H + 2 * pad, W + 2 * pad), dy.dtype)
    # One tap (u, v) at a time: its input positions s*i + u are distinct, so += is exact.
    for u in range(k):
        for v in range(k):
            contrib = np.tensordot(dy, w[:, :, u, v], axes=([1], [0]))  # (B, Ho, Wo, C)
            dxp[:, :, u:u + s * (Ho - 1) + 1:s, v:v + s * (Wo - 1) + 1:s] += \
                contrib.transpose(0, 3, 1, 2)
    dx = np.ascontiguousarray(dxp[:, :, pad:pad + H, pad:pad + W])
    return dx, {"w": dw, "b": db}


def conv2d_forward_naive(x: np.ndarray, w: np.ndarray, b: np.ndarray, stride: int = 1,
                         pad: int = 1) -> tuple[np.ndarray, tuple]:
    """Loop twin of `conv2d_forward` (same formula, shapes and result)."""
    B, _, H, W = x.shape
    F, _, k, _ = w.shape
    Ho, Wo = _conv_out(H, k, stride, pad), _conv_out(W, k, stride, pad)
    xp = _pad(x, pad)
    y = np.empty((B, F, Ho, Wo), np.result_type(x, w))
    for n in range(B):
        for f in range(F):
            for i in range(Ho):
                for j in range(Wo):
                    patch = xp[n, :, stride * i:stride * i + k, stride * j:stride * j + k]
                    y[n, f, i, j] = np.sum(patch * w[f]) + b[f]
    return y, (x.shape, w, stride, pad, xp)


def conv2d_backward_naive(dy: np.ndarray, cache: tuple) -> tuple[np.ndarray, dict]:
    """Loop twin of `conv2d_backward`: every output pixel sends dy back through its window."""
    x_shape, w, s, pad, xp = cache
    B, F, Ho, Wo = dy.shape
    k = w.shape[2]
    dw, db, dxp = np.zeros_like(w), np.zeros(F, dy.dtype), np.zeros_like(xp)
    for n in range(B):
        for f in range(F):
            for i in range(Ho):
                for j in range(Wo):
                    g = dy[n, f, i, j]
                    dw[f] += g * xp[n, :, s * i:s * i + k, s * j:s * j + k]
                    dxp[n, :, s * i:s * i + k, s * j:s * j + k] += g * w[f]
                    db[f] += g
    H, W = x_shape[2], x_shape[3]
    return dxp[:, :, pad:pad + H, pad:pad + W].copy(), {"w": dw, "b": db}


# --- max-pool 2x2, stride 2 -----------------------------------------------------------------
def maxpool2x2_forward(x: np.ndarray) -> tuple[np.ndarray, tuple]:
    """Sec. 3.1, the max pooling operator: 2x2 windows, stride 2.

        y[n, c, i, j] = max_{u, v in {0, 1}} x[n, c, 2i + u, 2j + v]

    An odd last row or column is dropped (floor), as in Caffe2 and PyTorch without
    ceil mode. On ties the gradient goes to the first maximum in row-major window
    order (u, v) = (0, 0), (0, 1), (1, 0), (1, 1), as PyTorch's max_pool2d.

    Parameters
    ----------
    x : ndarray, shape (B, C, H, W)

    Returns
    -------
    y : ndarray, shape (B, C, H // 2, W // 2)
    cache : tuple for `maxpool2x2_backward`
    """
    B, C, H, W = x.shape
    Hp, Wp = H // 2, W // 2
    win = (x[:, :, :2 * Hp, :2 * Wp].reshape(B, C, Hp, 2, Wp, 2)
           .transpose(0, 1, 2, 4, 3, 5).reshape(B, C, Hp, Wp, 4))
    arg = win.argmax(axis=-1)  # argmax returns the first maximum
    y = np.take_along_axis(win, arg[..., None], axis=-1)[..., 0]
    return y, (x.shape, arg)


def maxpool2x2_backward(dy: np.ndarray, cache: tuple) -> tuple[np.ndarray, dict]:
    """Gradient of `maxpool2x2_forward`: dy goes to the arg-max of each window, 0 elsewhere.

        dx[n, c, 2i + u, 2j + v] = dy[n, c, i, j] if (u, v) is the window's arg-max else 0

    Parameters
    ----------
    dy : ndarray, shape (B, C, Hp, Wp)

    Returns
    -------
    dx : ndarray, shape (B, C, H, W)
    grads : {} (no parameters)
    """
    x_shape, arg = cache
    B, C, Hp, Wp = dy.shape
    dwin = np.zeros((B, C, Hp, Wp, 4), dy.dtype)
    np.put_along_axis(dwin, arg[..., None], dy[..., None], axis=-1)
    dx = np.zeros(x_shape, dy.dtype)
    dx[:, :, :2 * Hp, :2 * Wp] = (dwin.reshape(B, C, Hp, Wp, 2, 2)
                                  .transpose(0, 1, 2, 4, 3, 5).reshape(B, C, 2 * Hp, 2 * Wp))
    return dx, {}


def maxpool2x2_forward_naive(x: np.ndarray) -> tuple[np.ndarray, tuple]:
    """Loop twin of `maxpool2x2_forward`; a strict > keeps the first maximum."""
    B, C, H, W = x.shape
    Hp, Wp = H // 2, W // 2
    y = np.empty((B, C, Hp, Wp), x.dtype)
    arg = np.empty((B, C, Hp, Wp), np.int64)
    for n in range(B):
        for c in range(C):
            for i in range(Hp):
                for j in range(Wp):
                    best, where = x[n, c, 2 * i, 2 * j], 0
                    for o, (u, v) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
                        if x[n, c, 2 * i + u, 2 * j + v] > best:
                            best, where = x[n, c, 2 * i + u, 2 * j + v], o
                    y[n, c, i, j], arg[n, c, i, j] = best, where
    return y, (x.shape, arg)


def maxpool2x2_backward_naive(dy: np.ndarray, cache: tuple) -> tuple[np.ndarray, dict]:
    """Loop twin of `maxpool2x2_backward`."""
    x_shape, arg = cache
    B, C, Hp, Wp = dy.shape
    dx = np.zeros(x_shape, dy.dtype)
    for n in range(B):
        for c in range(C):
            for i in range(Hp):
                for j in range(Wp):
                    u, v = divmod(int(arg[n, c, i, j]), 2)
                    dx[n, c, 2 * i + u, 2 * j + v] = dy[n, c, i, j]
    return dx, {}


# --- dense (fully connected) ----------------------------------------------------------------
def dense_forward(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, tuple]:
    """Sec. 3.1, a fully connected layer (both of them; the ReLU is a separate layer).

        y[n, o] = b[o] + sum_i x[n, i] * w[o, i]        (y = x @ w.T + b)

    Parameters
    ----------
    x : ndarray, shape (B, D_in)
    w : ndarray, shape (D_out, D_in)  (PyTorch Linear layout)
    b : ndarray, shape (D_out,)

    Returns
    -------
    y : ndarray, shape (B, D_out)
    cache : tuple for `dense_backward`
    """
    return x @ w.T + b, (x, w)


def dense_backward(dy: np.ndarray, cache: tuple) -> tuple[np.ndarray, dict]:
    """Gradients of `dense_forward`.

        dx = dy @ w    dw = dy.T @ x    db = sum_n dy[n]

    Parameters
    ----------
    dy : ndarray, shape (B, D_out)

    Returns
    -------
    dx : ndarray, shape (B, D_in)
    grads : {"w": (D_out, D_in), "b": (D_out,)}
    """
    x, w = cache
    return dy @ w, {"w": dy.T @ x, "b": dy.sum(axis=0)}


def dense_forward_naive(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, tuple]:
    """Loop twin of `dense_forward`."""
    B, (D_out, D_in) = x.shape[0], w.shape
    y = np.empty((B, D_out), np.result_type(x, w))
    for n in range(B):
        for o in range(D_out):
            acc = b[o]
            for i in range(D_in):
                acc = acc + x[n, i] * w[o, i]
            y[n, o] = acc
    return y, (x, w)


def dense_backward_naive(dy: np.ndarray, cache: tuple) -> tuple[np.ndarray, dict]:
    """Loop twin of `dense_backward`."""
    x, w = cache
    B, D_out = dy.shape
    dx, dw, db = np.zeros_like(x), np.zeros_like(w), np.zeros(D_out, dy.dtype)
    for n in range(B):
        for o in range(D_out):
            db[o] += dy[n, o]
            for i in range(x.shape[1]):
                dx[n, i] += dy[n, o] * w[o, i]
                dw[o, i] += dy[n, o] * x[n, i]
    return dx, {"w": dw, "b": db}


# --- ReLU -----------------------------------------------------------------------------------
def relu_forward(x: np.ndarray) -> tuple[np.ndarray, tuple]:
    """Sec. 3.1, the ReLU activation of the first fully connected layer.

        y = max(x, 0)

    Parameters
    ----------
    x : ndarray, any shape

    Returns
    -------
    y : ndarray, shape of x
    cache : tuple for `relu_backward`
    """
    return np.maximum(x, 0), (x,)


def relu_backward(dy: np.ndarray, cache: tuple) -> tuple[np.ndarray, dict]:
    """Gradient of `relu_forward`; the sub-gradient at 0 is taken as 0 (as PyTorch).

        dx = dy * [x > 0]

    Parameters
    ----------
    dy : ndarray, shape of x

    Returns
    -------
    dx : ndarray, shape of x
    grads : {} (no parameters)
    """
    (x,) = cache
    return dy * (x > 0), {}


def relu_forward_naive(x: np.ndarray) -> tuple[np.ndarray, tuple]:
    """Loop twin of `relu_forward`."""
    y = np.empty_like(x)
    for idx in np.ndindex(x.shape):
        y[idx] = x[idx] if x[idx] > 0 else 0
    return y, (x,)


def relu_backward_naive(dy: np.ndarray, cache: tuple) -> tuple[np.ndarray, dict]:
    """Loop twin of `relu_backward`."""
    (x,) = cache
    dx = np.zeros_like(dy)
    for idx in np.ndindex(x.shape):
        if x[idx] > 0:
            dx[idx] = dy[idx]
    return dx, {}
