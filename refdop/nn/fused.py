"""The Q-network (Sec. 3.1) as BLAS calls: conv + max-pool as one matmul, reused buffers.

QNetwork runs the Numba kernels of refdop/nn/kernel.py. This earlier formulation is
kept as a second, independent fast path: tests compare it with the reference layers
and torch, and benchmarks/bench_qnet.py times it as the "old" path.

The reference layers (refdop/nn/layers.py) compute conv2d, then max-pool 2x2. Here the
two are fused. Pooled pixel (i, j) is the max over the 2x2 conv outputs
(2i + dy, 2j + dx), dy, dx in {0, 1}; together those four outputs read one P x P patch
of the padded input, P = stride + k (a 4x4 patch for the paper-size 3x3 conv, stride 1).
So one matmul computes all four candidates of every window at once:

    patches[(c, u, v), (i, j, n)] = xp[n, c, 2 s i + u, 2 s j + v]        (K, N)
    W4[(o, f), (c, u, v)]         = w[f, c, u - s dy_o, v - s dx_o]      (4F, K), 0 off-kernel
    Y4 = W4 @ patches                                                    (4F, N)
    pooled[f, (i, j, n)] = b[f] + max_o Y4[(o, f), (i, j, n)]

with K = C P^2, N = Hp Wp B and o = 2 dy + dx. The bias is added after the max: it is
the same for the four candidates, and rounding is monotone, so max(a + b) == max(a) + b
bit for bit.

Layout: "feature-major, batch innermost". Rows are features, columns (i, j, n) with
the sample n fastest. Each candidate block Y4[o] is contiguous, so the max is three
fast `np.maximum` calls; and `pooled`, read as (F Hp Wp, B), is already the transposed
fc1 input featT[(f, i, j), n], in the NCHW flattening order. So fc1 runs as
hT = W1 @ featT, a plain row-major gemm (about 2x faster in OpenBLAS than
feat @ W1.T at B = 32), and no transpose of the pooled map is needed either way.

The backward pass routes dL/dpooled to the winning candidate of each window (the
first maximum in row-major order, as PyTorch) and folds dW4 back onto the k x k
kernel. It returns no input gradient: the network's input is the image.

`FusedQNet` runs the whole network this way and keeps its buffers between calls
(sized for the largest batch seen; they never shrink), because allocating the
multi-megabyte patch matrix each call costs page faults.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import as_strided, sliding_window_view

#: Row-major order of the four candidates of a 2x2 pooling window: o = 2 * dy + dx.
OFFSETS = ((0, 0), (0, 1), (1, 0), (1, 1))


# --- the fused conv + max-pool kernel, as small pieces ----------------------------------------
def kernel_slots(a4: np.ndarray, k: int, stride: int) -> np.ndarray:
    """view[dy, dx, f, c, u, v] = a4[2 dy + dx, f, c, s dy + u, s dx + v], a strided view.

    a4 : C-contiguous (4, F, C, P, P), P = stride + k -> view (2, 2, F, C, k, k).
    The four kernel copies of W4 sit at regular offsets, so one view reaches them all:
    `view[...] = w` is `expand_kernel` and `view.sum(axis=(0, 1))` is `fold_kernel`,
    each a single NumPy call. The view's elements are distinct (one copy per o).
    """
    _, F, C, P, _ = a4.shape
    e = a4.itemsize
    s_o, s_u = F * C * P * P * e, P * e  # strides of o and of the patch row u
    return as_strided(a4, shape=(2, 2, F, C, k, k),
                      strides=(2 * s_o + stride * s_u, s_o + stride * e, C * P * P * e,
                               P * P * e, s_u, e))


def expand_kernel(w: np.ndarray, stride: int, out: np.ndarray) -> np.ndarray:
    """W4[o, f, c, s dy + u, s dx + v] = w[f, c, u, v]: the kernel at each window offset.

    w : (F, C, k, k); out : C-contiguous (4, F, C, P, P), P = stride + k. `out` must be
    zero outside the four kernel copies (allocate it with zeros once; this writes only
    the copies).
    """
    kernel_slots(out, w.shape[2], stride)[...] = w
    return out


def fold_kernel(g4: np.ndarray, stride: int, k: int) -> np.ndarray:
    """Adjoint of `expand_kernel`: dw[f, c, u, v] = sum_o dW4[o, f, c, s dy + u, s dx + v].

    g4 : C-contiguous (4, F, C, P, P) -> dw : (F, C, k, k).
    """
    return kernel_slots(g4, k, stride).sum(axis=(0, 1))


def patch_view(xp: np.ndarray, P: int, stride: int, Hp: int, Wp: int) -> np.ndarray:
    """view[c, u, v, i, j, n] = xp[n, c, 2 s i + u, 2 s j + v], no copy.

    xp : (B, C, Hq, Wq) padded input -> (C, P, P, Hp, Wp, B) strided view; copied into
    patches.reshape(C, P, P, Hp, Wp, B), it is the patch matrix (K, Hp Wp B).
    """
    win = sliding_window_view(xp, (P, P), axis=(2, 3))[:, :, ::2 * stride, ::2 * stride]
    return win[:, :, :Hp, :Wp].transpose(1, 4, 5, 2, 3, 0)


def pool_max(y4: np.ndarray, out: np.ndarray, temps: tuple[np.ndarray, np.ndarray],
             wins: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> np.ndarray:
    """out = max_o y4[o]; as a tournament that records who won when `wins` is given.

    y4 : (4, F, N); out, temps : (F, N); wins : three bool (F, N) arrays or None.
    wins = (y1 > y0, y3 > y2, max(y2, y3) > max(y0, y1)). A strict > keeps the earlier
    candidate on ties, so the winner is the first maximum in row-major window order.
    Without `wins` (inference) a running max reads less memory; max is exact, so both
    orders give the same values (up to the sign of a zero).
    """
    if wins is None:
        np.maximum(y4[0], y4[1], out=out)
        np.maximum(out, y4[2], out=out)
        return np.maximum(out, y4[3], out=out)
    m01, m23 = temps
    np.maximum(y4[0], y4[1], out=m01)
    np.maximum(y4[2], y4[3], out=m23)
    np.maximum(m01, m23, out=out)
    np.greater(y4[1], y4[0], out=wins[0])
    np.greater(y4[3], y4[2], out=wins[1])
    np.greater(m23, m01, out=wins[2])
    return out


def route_to_winners(dpool: np.ndarray, wins: tuple, out: np.ndarray,
                     temps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """dY4[o] = dpool where candidate o won its window, else 0 (the max-pool backward).

    dpool, temps : (F, N); out : (4, F, N). Multiplying by a bool and subtracting that
    product are both exact, so each dpool value lands unchanged in exactly one block.
    """
    a01, a23, a_hi = wins
    t_hi, t_lo = temps
    np.multiply(dpool, a_hi, out=t_hi)   # windows won by the bottom row (o = 2, 3)
    np.subtract(dpool, t_hi, out=t_lo)   # windows won by the top row (o = 0, 1)
    np.multiply(t_lo, a01, out=out[1])
    np.subtract(t_lo, out[1], out=out[0])
    np.multiply(t_hi, a23, out=out[3])
    np.subtract(t_hi, out[3], out=out[2])
    return out


def fresh(shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    """np.empty(shape), with one element per 4 KiB page written by this thread.

    Measured: the 64 x 2048 fc1 gradient gemm at B = 32 took 215 us when its output
    was freshly allocated memory and 60 us when the memory had been written before,
    with 2 OpenBLAS threads (no difference with 1): the worker threads take the page
    faults. Touching the pages here first costs a strided write of one value per page.
    """
    a = np.empty(shape, dtype)
    a.reshape(-1)[::4096 // a.itemsize] = 0
    return a


def outer_sum(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b.T for a (M, B), b (N, B) -> a fresh (M, N): a dense layer's weight gradient
    dW = dY^T X, from the transposed (feature, sample) arrays of the fast path.

    At B == 1 this is an outer product, where OpenBLAS's gemm is about 6x slower than
    einsum (about 160 us against 28 us for the 64 x 2048 fc1 gradient); B == 1 is a
    common mini-batch early in DOP, when D^{0:i} holds only a few transitions.
    """
    out = fresh((a.shape[0], b.shape[0]), np.result_type(a, b))
    if a.shape[1] == 1:
        return np.einsum("ib,jb->ij", a, b, out=out)
    return np.matmul(a, b.T, out=out)


def _geometry(C: int, H: int, W: int, k: int, stride: int, pad: int) -> tuple[int, ...]:
    """(Hq, Wq, Hp, Wp, P): padded input size, pooled output size, patch side."""
    Ho, Wo = (H + 2 * pad - k) // stride + 1, (W + 2 * pad - k) // stride + 1
    return H + 2 * pad, W + 2 * pad, Ho // 2, Wo // 2, stride + k


def conv_pool_forward(x: np.ndarray, w: np.ndarray, b: np.ndarray, stride: int = 1,
                      pad: int = 1) -> tuple[np.ndarray, tuple]:
    """Sec. 3.1, conv then max-pool 2x2, fused (module docstring); allocates its outputs.

        y[n, f, i, j] = b[f] + max_{dy, dx} (w * xp)[n, f, 2i + dy, 2j + dx]

    Equal to `maxpool2x2_forward(conv2d_forward(x, w, b, stride, pad))` up to the
    summation order inside each dot product.

    Parameters
    ----------
    x : ndarray, shape (B, C, H, W)
    w : ndarray, shape (F, C, k, k)
    b : ndarray, shape (F,)

    Returns
    -------
    y : ndarray, shape (B, F, Hp, Wp), Hp = Ho // 2 with Ho the conv output height
    cache : tuple for `conv_pool_backward`
    """
    B, C, H, W = x.shape
    F, _, k, _ = w.shape
    Hq, Wq, Hp, Wp, P = _geometry(C, H, W, k, stride, pad)
    N = B * Hp * Wp
    xp = np.zeros((B, C, Hq, Wq), x.dtype)
    xp[:, :, pad:pad + H, pad:pad + W] = x
    patches = np.empty((C * P * P, N), x.dtype)
    np.copyto(patches.reshape(C, P, P, Hp, Wp, B), patch_view(xp, P, stride, Hp, Wp))
    w4 = expand_kernel(w, stride, np.zeros((4, F, C, P, P), w.dtype))
    y4 = (w4.reshape(4 * F, -1) @ patches).reshape(4, F, N)
    wins = tuple(np.empty((F, N), bool) for _ in range(3))
    temps = (np.empty((F, N), y4.dtype), np.empty((F, N), y4.dtype))
    pooled = pool_max(y4, np.empty((F, N), y4.dtype), temps, wins)
    pooled += b[:, None]
    y = pooled.reshape(F, Hp, Wp, B).transpose(3, 0, 1, 2).copy()
    return y, (patches, wins, stride, k)


def conv_pool_backward(dy: np.ndarray, cache: tuple) -> tuple[None, dict[str, np.ndarray]]:
    """Gradients of `conv_pool_forward`, given dL/dy.

        dY4[o, f, m] = dy[f, m] if candidate o won window m = (i, j, n) else 0
        dW4 = dY4 @ patches.T        dw = fold(dW4)        db[f] = sum_m dy[f, m]

    Parameters
    ----------
    dy : ndarray, shape (B, F, Hp, Wp)

    Returns
    -------
    dx : None (the fused kernel is the first layer; use the reference layers for dx)
    grads : {"w": (F, C, k, k), "b": (F,)}
    """
    patches, wins, stride, k = cache
    B, F, Hp, Wp = dy.shape
    dpool = np.ascontiguousarray(dy.transpose(1, 2, 3, 0)).reshape(F, -1)
    dy4 = route_to_winners(dpool, wins, np.empty((4,) + dpool.shape, dy.dtype),
                           (np.empty_like(dpool), np.empty_like(dpool)))
    g4 = dy4.reshape(4 * F, -1) @ patches.T
    P = stride + k
    dw = fold_kernel(g4.reshape(4, F, -1, P, P), stride, k)
    return None, {"w": dw, "b": dpool.sum(axis=1)}


# --- the whole network on preallocated buffers -----------------------------------------------
class FusedQNet:
    """Fast forward/backward of conv -> max-pool -> dense ReLU -> dense (Sec. 3.1).

    One instance owns one set of buffers; a forward with `train=True` keeps in them
    what `backward` needs, so do not run another forward on the same instance in
    between (QNetwork keeps one instance for inference and one for training).

    Parameters are passed in on every call as the dict of QNetwork.params:
    conv.w (F, C, k, k), conv.b (F,), fc1.w (hidden, F Hp Wp), fc1.b (hidden,),
    fc2.w (A, hidden), fc2.b (A,). fc1's input is the pooled map flattened in NCHW
    order (f, i, j), as `reshape(B, -1)` of a (B, F, Hp, Wp) array.

    Buffers, for up to cap samples (N = Hp Wp cap, K = C P^2, D = F Hp Wp), all
    "transposed": features in rows, samples in the fastest-varying column index:
        xpad (cap, C, Hq, Wq) zero-bordered input   patches (K, N)    y4, dy4 (4F, N)
        pooled = featT, dpool (F, N) = (D, B)        temps (F, N)      wins 3 x (F, N) bool
        hT, dhT (hidden, B)                          q (B, A)
    The views for a batch of B samples are made once per B and kept.
    """

    def __init__(self, obs_shape: tuple[int, int, int], n_filters: int, k: int, stride: int,
                 pad: int, dtype: np.dtype):
        C, H, W = obs_shape
        self.C, self.H, self.W, self.F, self.k = C, H, W, n_filters, k
        self.stride, self.pad, self.dtype = stride, pad, np.dtype(dtype)
        self.Hq, self.Wq, self.Hp, self.Wp, self.P = _geometry(C, H, W, k, stride, pad)
        self.nP = self.Hp * self.Wp
        self.K = C * self.P * self.P
        self.w4 = np.zeros((4, n_filters, C, self.P, self.P), self.dtype)
        self.w4_slots = kernel_slots(self.w4, k, stride)
        self.w4_2d = self.w4.reshape(4 * n_filters, self.K)
        self.g4 = np.empty_like(self.w4)
        self.g4_slots = kernel_slots(self.g4, k, stride)
        self.cap, self._sizes = 0, (0, 0)  # buffers hold `cap` samples of (hidden, A)
        self._views: dict[int, dict[str, np.ndarray]] = {}
        self.B = 0  # batch size of the last forward(train=True); 0 when there is none

    def _ensure(self, B: int, hidden: int, A: int) -> None:
        """Grow the buffers to hold B samples (kept; never shrunk)."""
        if B <= self.cap and self._sizes == (hidden, A):
            return
        cap = max(B, self.cap)
        F, N, dt = self.F, cap * self.nP, self.dtype
        self.xpad = np.zeros((cap, self.C, self.Hq, self.Wq), dt)  # borders stay zero
        self.buf = {name: np.empty(size, dtype) for name, size, dtype in (
            ("patches", self.K * N, dt), ("y4", 4 * F * N, dt), ("pooled", F * N, dt),
            ("t1", F * N, dt), ("t2", F * N, dt), ("a01", F * N, bool), ("a23", F * N, bool),
            ("a_hi", F * N, bool), ("hT", cap * hidden, dt), ("q", cap * A, dt),
            ("dhT", cap * hidden, dt), ("dpool", F * N, dt), ("dy4", 4 * F * N, dt))}
        self.cap, self._sizes, self._views = cap, (hidden, A), {}

    def _views_for(self, B: int) -> dict[str, np.ndarray]:
        """Views of the buffers for a batch of B samples (made once per B)."""
        v = self._views.get(B)
        if v is not None:
            return v
        F, K, N, D, (hidden, A) = self.F, self.K, B * self.nP, self.F * self.nP, self._sizes
        b, pad, H, W = self.buf, self.pad, self.H, self.W

        def first(name, *shape):
            return b[name][:int(np.prod(shape))].reshape(shape)

        v = {"x_in": self.xpad[:B, :, pad:pad + H, pad:pad + W],
             "patch_src": patch_view(self.xpad[:B], self.P, self.stride, self.Hp, self.Wp),
             "patches": first("patches", K, N), "y4": first("y4", 4 * F, N),
             "pooled": first("pooled", F, N), "temps": (first("t1", F, N), first("t2", F, N)),
             "wins": (first("a01", F, N), first("a23", F, N), first("a_hi", F, N)),
             "hT": first("hT", hidden, B), "q": first("q", B, A), "dhT": first("dhT", hidden, B),
             "dpool": first("dpool", F, N), "dy4": first("dy4", 4, F, N)}
        v["patch_dst"] = v["patches"].reshape(self.C, self.P, self.P, self.Hp, self.Wp, B)
        v["y4_blocks"] = v["y4"].reshape(4, F, N)
        v["featT"] = v["pooled"].reshape(D, B)  # (f, i, j) rows: the NCHW flattening
        v["dfeatT"] = v["dpool"].reshape(D, B)
        if len(self._views) > 64:  # q_values sees many batch sizes; keep the cache small
            self._views.clear()
        self._views[B] = v
        return v

    def forward(self, p: dict[str, np.ndarray], x: np.ndarray, out: np.ndarray | None = None,
                train: bool = False) -> np.ndarray:
        """Q(x) for x (B, C, H, W) -> (B, A), written into `out` (or an internal buffer).

        With train=True the result is an internal buffer, valid until the next forward.
        """
        B = x.shape[0]
        self._ensure(B, p["fc1.w"].shape[0], p["fc2.w"].shape[0])
        v = self._views_for(B)
        v["x_in"][...] = x  # casts to the net's dtype
        np.copyto(v["patch_dst"], v["patch_src"])
        self.w4_slots[...] = p["conv.w"]  # expand_kernel
        np.matmul(self.w4_2d, v["patches"], out=v["y4"])
        pooled = pool_max(v["y4_blocks"], v["pooled"], v["temps"], v["wins"] if train else None)
        pooled += p["conv.b"][:, None]
        hT = v["hT"]
        np.matmul(p["fc1.w"], v["featT"], out=hT)  # hT = W1 @ featT: (hidden, B)
        hT += p["fc1.b"][:, None]
        np.maximum(hT, 0, out=hT)
        q = v["q"] if out is None else out
        np.matmul(hT.T, p["fc2.w"].T, out=q)
        q += p["fc2.b"]
        self.B = B if train else 0
        return q

    def backward(self, p: dict[str, np.ndarray], dq: np.ndarray) -> dict[str, np.ndarray]:
        """dL/dparams given dL/dQ (B, A) for the last `forward(..., train=True)`.

        Returns fresh arrays (the caller may keep them), keyed like the parameters.
        """
        B = self.B
        if B == 0 or dq.shape[0] != B:
            raise RuntimeError("FusedQNet.backward needs the forward(train=True) of this batch")
        v = self._views_for(B)
        hT, dhT, dpool = v["hT"], v["dhT"], v["dpool"]
        dqT = np.ascontiguousarray(dq.T)  # (A, B)
        g = {"fc2.w": outer_sum(dqT, hT), "fc2.b": dq.sum(axis=0)}
        np.matmul(p["fc2.w"].T, dqT, out=dhT)
        dhT *= hT > 0  # ReLU: h > 0 exactly where its input was > 0
        g["fc1.w"], g["fc1.b"] = outer_sum(dhT, v["featT"]), dhT.sum(axis=1)
        np.matmul(p["fc1.w"].T, dhT, out=v["dfeatT"])  # dpool = W1.T @ dhT: (D, B)
        g["conv.b"] = dpool.sum(axis=1)
        dy4 = route_to_winners(dpool, v["wins"], v["dy4"], v["temps"])
        np.matmul(dy4.reshape(4 * self.F, -1), v["patches"].T,
                  out=self.g4.reshape(4 * self.F, self.K))
        g["conv.w"] = self.g4_slots.sum(axis=(0, 1))  # fold_kernel
        return {name: g[name] for name in ("conv.w", "conv.b", "fc1.w", "fc1.b", "fc2.w",
                                           "fc2.b")}
