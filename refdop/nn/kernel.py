"""The Q-network's fast path (Sec. 3.1) as Numba kernels: one call per forward, one per backward.

    obs (B, C, H, W) -> conv 3x3, pad 1, stride s, F filters -> max-pool 2x2
        -> flatten (B, F Hp Wp) -> dense + ReLU (hidden) -> dense (A) = Q(s, .)

The formulas are those of the reference layers (refdop/nn/layers.py); only the loop
order differs. Every loop that LLVM vectorises runs over independent outputs
("lanes"), never over a sum, and the kernels are compiled without fastmath, so no
multiply-add is fused and no sum is reordered: each output is computed by the same
sequence of roundings however many lanes a loop has. Hence:

- A row of Q depends on its own image and the weights only, not on the batch it is
  computed in (nor on its position in it, nor on thread counts: there are none).
  tests/test_nn_kernel.py checks this bit for bit.
- The per-element order of each sum is fixed (written below) and differs from the
  reference layers' BLAS order; float64 results agree with them to about 1e-15.

Layout: "batch innermost". The packed input is xT[c, r % s, q % s, r // s, q // s, b] =
xp[b, c, r, q] (xp = the zero-padded image, its rows and columns split by their phase
mod the stride s). The conv computes lanes n = (i, j, b) over a few conv rows i, all
columns j < Wqs (those >= 2 Wp are computed and dropped) and all samples b: for tap
(u, v) those lanes read one contiguous run of xT (plane (c, u % s, v % s), from row
i + u // s, column v // s), so one vectorised loop covers every lane. Pooled maps and
hidden units are stored transposed, featT[(f, i, j), b] (fc1's input in NCHW flattening
order) and hT[o, b]. Dense layers then run as hT[o, :] += w[o, d] * featT[d, :] over
the B lanes, or, for batches too small to vectorise, one sample at a time in the same
order.

Sums, per output element (each written in the loops as one statement):
    conv   y = (sum over c of ((t00 + t01 + t02) + (t10 + t11 + t12) + (t20 + t21 + t22)))
           + b[f], t_uv = w[f, c, u, v] x[c, s i + u, s j + v]; channels in order from 0
    dense  y = (sum over blocks d = 0, 4, 8, .. of ((w_d x_d + w_d+1 x_d+1) + (w_d+2 x_d+2
           + w_d+3 x_d+3)), then the last D % 4 terms one by one) + b[o]
Conventions (as the reference layers and PyTorch): the max-pool routes its gradient to
the first maximum in row-major window order, or to the first nan; ReLU(x) = max(x, 0)
with nan kept; ReLU'(0) = 0. A 2x2 window reads conv rows and columns < 2 Hp, 2 Wp: an
odd last conv row or column is never computed.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: batches below this size run the dense layers and the pool a sample at a time (the
#: same arithmetic: only the speed differs); passed to the kernels as `small`
SMALL_BATCH = 8
#: lanes the conv aims at per loop (enough conv rows at once); passed as `conv_lanes`
CONV_LANES = 2048


@njit(cache=True, error_model="numpy")
def pack_input(x, stride, pad):
    """xT[c, r % s, q % s, r // s, q // s, b] = xp[b, c, r, q], xp = x zero-padded by `pad`.

    x : (B, C, H, W) -> xT : (C, s, s, Hqs + 1, Wqs, B), Hqs = ceil((H + 2 pad) / s), Wqs
    likewise. Splitting rows and columns by their phase mod s makes every conv tap a
    contiguous run (module docstring); the extra zero row takes the reads of the unused
    columns past the last row.
    """
    B, C, H, W = x.shape
    s = stride
    Hqs, Wqs = (H + 2 * pad + s - 1) // s, (W + 2 * pad + s - 1) // s
    xT = np.zeros((C, s, s, Hqs + 1, Wqs, B), x.dtype)
    plane = (Hqs + 1) * Wqs * B
    col = np.empty(W, np.uint64)  # where column q lands, from its row's start
    for q in range(W):
        col[q] = ((q + pad) % s) * plane + ((q + pad) // s) * B
    dst, src = xT.reshape(xT.size), x.reshape(x.size)
    # unsigned indices: no negative-index wraparound test in the inner loop
    uB, uW, chw = np.uint64(B), np.uint64(W), np.uint64(C * H * W)
    for c in range(C):
        for r in range(H):
            rp = r + pad
            row = np.uint64((c * s + rp % s) * s * plane + (rp // s) * Wqs * B)
            frm = np.uint64((c * H + r) * W)
            for b in range(uB):  # a (B, W) tile: contiguous reads, writes within 4 W B bytes
                s0, d0 = frm + b * chw, row + b
                for q in range(uW):
                    dst[d0 + col[q]] = src[s0 + q]
    return xT


@njit(cache=True, error_model="numpy")
def conv_rows(xf, w, bias, s, plane, RB, B, i0, L, acc_all):
    """acc_all[f, n] = conv output at lanes n = (i - i0, j, b), conv rows i0, i0 + 1, ...

    xf: the packed input, flat; L lanes (a whole number of rows of RB = Wqs B lanes).
    Tap (u, v) reads the run of plane (c, u % s, v % s) that starts at row i0 + u // s,
    column v // s: one contiguous run for every tap, so the loop over n vectorises.
    """
    C = w.shape[1]
    for f in range(w.shape[0]):
        acc = acc_all[f]
        for n in range(L):
            acc[n] = 0
        for c in range(C):
            p0 = (c * s * s) * plane + i0 * RB  # tap (0, 0); the others are offsets from it
            p1 = p0 + (1 % s) * plane + (1 // s) * B
            p2 = p0 + (2 % s) * plane + (2 // s) * B
            d1 = (1 % s) * s * plane + (1 // s) * RB  # from row u = 0 to u = 1
            d2 = (2 % s) * s * plane + (2 // s) * RB
            x00, x01, x02 = xf[p0:p0 + L], xf[p1:p1 + L], xf[p2:p2 + L]
            x10, x11, x12 = xf[p0 + d1:p0 + d1 + L], xf[p1 + d1:p1 + d1 + L], xf[p2 + d1:]
            x20, x21, x22 = xf[p0 + d2:p0 + d2 + L], xf[p1 + d2:p1 + d2 + L], xf[p2 + d2:]
            k = w[f, c]
            w00, w01, w02 = k[0, 0], k[0, 1], k[0, 2]
            w10, w11, w12 = k[1, 0], k[1, 1], k[1, 2]
            w20, w21, w22 = k[2, 0], k[2, 1], k[2, 2]
            for n in range(L):
                acc[n] += ((w00 * x00[n] + w01 * x01[n] + w02 * x02[n])
                           + (w10 * x10[n] + w11 * x11[n] + w12 * x12[n])
                           + (w20 * x20[n] + w21 * x21[n] + w22 * x22[n]))
        bf = bias[f]
        for n in range(L):
            acc[n] = acc[n] + bf


@njit(cache=True, error_model="numpy")
def conv_pool(xT, w, bias, Hp, Wp, featT, arg, small, conv_lanes):
    """Conv 3x3 (stride s, bias) then max-pool 2x2, a few conv rows at a time.

    xT (C, s, s, Hqs + 1, Wqs, B) from `pack_input`; w (F, C, 3, 3); bias (F,).
    Writes featT (F Hp Wp, B), the pooled map transposed, and arg (F Hp Wp, B) int8,
    the winner o = 2 dy + dx of each window. Conv columns j >= 2 Wp are computed in the
    lanes and ignored.
    """
    _, s, _, Hq1, Wqs, B = xT.shape
    F = w.shape[0]
    RB = Wqs * B
    pairs = max(1, min(Hp, conv_lanes // (2 * RB)))  # row pairs per chunk
    acc_all = np.empty((F, 2 * pairs * RB), xT.dtype)
    xf = xT.reshape(xT.size)
    featf, argf = featT.reshape(featT.size), arg.reshape(arg.size)
    for ip0 in range(0, Hp, pairs):
        n_pairs = min(pairs, Hp - ip0)
        conv_rows(xf, w, bias, s, Hq1 * RB, RB, B, 2 * ip0, 2 * n_pairs * RB, acc_all)
        for f in range(F):
            acc = acc_all[f]
            for t in range(n_pairs):
                out = (f * Hp + ip0 + t) * Wp * B
                _pool_rows(acc[2 * t * RB:(2 * t + 1) * RB], acc[(2 * t + 1) * RB:],
                           Wp, B, featf[out:out + Wp * B], argf[out:out + Wp * B], small)


@njit(cache=True, error_model="numpy")
def _pool_rows(top, bottom, Wp, B, out, arg, small):
    """Max-pool 2x2 of two conv rows (lanes (j, b)) into out[(jp, b)], the winner into arg.

    The candidates of window (jp, b), in row-major order, are top[(2 jp, b)], top[(2 jp + 1,
    b)], bottom[(2 jp, b)], bottom[(2 jp + 1, b)]. Unsigned indices: no negative-index test;
    the samples are the inner loop (vectorised) unless there are too few of them.
    """
    uB = np.uint64(B)
    if B < small:
        for b in range(uB):
            for jp in range(np.uint64(Wp)):
                _pool4(top, bottom, np.uint64(2) * jp * uB + b, uB, out, arg, jp * uB + b)
    else:
        for jp in range(Wp):
            a, o = np.uint64(2 * jp * B), np.uint64(jp * B)
            for b in range(uB):
                _pool4(top, bottom, a + b, uB, out, arg, o + b)


@njit(cache=True, error_model="numpy", inline="always")
def _pool4(top, bottom, a, step, out, arg, o):
    """out[o] = the first maximum of top[a], top[a + step], bottom[a], bottom[a + step], and
    arg[o] its index: strict >, so a tie keeps the earlier one; a nan wins (the first)."""
    best, w = top[a], 0
    t = top[a + step]
    take = (t > best) | ((t != t) & (best == best))
    best, w = (t, 1) if take else (best, w)
    t = bottom[a]
    take = (t > best) | ((t != t) & (best == best))
    best, w = (t, 2) if take else (best, w)
    t = bottom[a + step]
    take = (t > best) | ((t != t) & (best == best))
    best, w = (t, 3) if take else (best, w)
    out[o] = best
    arg[o] = w


@njit(cache=True, error_model="numpy")
def _dense_small(wt, XT, bias, outT):
    """`dense` one sample at a time, four outputs at once (four independent sums in
    flight); each is the blocked sum of the module docstring, as in the lane loop."""
    M, D = wt.shape
    D4 = D - D % 4
    zero = np.zeros(1, outT.dtype)[0]
    for b in range(XT.shape[1]):
        x = np.empty(D, XT.dtype)  # the sample, contiguous
        for d in range(D):
            x[d] = XT[d, b]
        for o0 in range(0, M, 4):
            o1, o2, o3 = min(o0 + 1, M - 1), min(o0 + 2, M - 1), min(o0 + 3, M - 1)
            r0, r1, r2, r3 = wt[o0], wt[o1], wt[o2], wt[o3]
            a0 = a1 = a2 = a3 = zero
            for d in range(0, D4, 4):
                x0, x1, x2, x3 = x[d], x[d + 1], x[d + 2], x[d + 3]
                a0 += (r0[d] * x0 + r0[d + 1] * x1) + (r0[d + 2] * x2 + r0[d + 3] * x3)
                a1 += (r1[d] * x0 + r1[d + 1] * x1) + (r1[d + 2] * x2 + r1[d + 3] * x3)
                a2 += (r2[d] * x0 + r2[d + 1] * x1) + (r2[d + 2] * x2 + r2[d + 3] * x3)
                a3 += (r3[d] * x0 + r3[d + 1] * x1) + (r3[d + 2] * x2 + r3[d + 3] * x3)
            for d in range(D4, D):
                a0 += r0[d] * x[d]
                a1 += r1[d] * x[d]
                a2 += r2[d] * x[d]
                a3 += r3[d] * x[d]
            # past M, o1..o3 repeat the last row: the same sum, stored again
            outT[o3, b] = a3 + bias[o3]
            outT[o2, b] = a2 + bias[o2]
            outT[o1, b] = a1 + bias[o1]
            outT[o0, b] = a0 + bias[o0]


@njit(cache=True, error_model="numpy")
def dense(wt, XT, bias, relu, outT, small):
    """outT[o, b] = bias[o] + sum_d wt[o, d] XT[d, b] (the order of the module docstring),
    then max(., 0) if relu. wt (M, D), XT (D, B), bias (M,), outT (M, B).

    B >= small: the B samples are the lanes. Smaller B: a sample at a time, the
    same sums as scalars (so the same bits).
    """
    M, D = wt.shape
    B = XT.shape[1]
    D4 = D - D % 4
    if B < small:
        _dense_small(wt, XT, bias, outT)
    else:
        for o in range(M):
            acc = outT[o]
            wo = wt[o]
            for b in range(B):
                acc[b] = 0
            for d in range(0, D4, 4):
                w0, w1, w2, w3 = wo[d], wo[d + 1], wo[d + 2], wo[d + 3]
                x0, x1, x2, x3 = XT[d], XT[d + 1], XT[d + 2], XT[d + 3]
                for b in range(B):
                    acc[b] += (w0 * x0[b] + w1 * x1[b]) + (w2 * x2[b] + w3 * x3[b])
            for d in range(D4, D):
                w0, x0 = wo[d], XT[d]
                for b in range(B):
                    acc[b] += w0 * x0[b]
            bo = bias[o]
            for b in range(B):
                acc[b] = acc[b] + bo
    if relu:
        for o in range(M):
            row = outT[o]
            for b in range(B):
                v = row[b]
                row[b] = v if (v > 0) | (v != v) else 0


@njit(cache=True, error_model="numpy")
def forward(x, conv_w, conv_b, fc1_w, fc1_b, fc2_w, fc2_b, stride, pad, Hp, Wp, q, small,
            conv_lanes):
    """Q(x) into q (B, A); returns what the backward pass needs: (xT, featT, arg, hT).

    x (B, C, H, W) in the weights' dtype; shapes of the weights as QNetwork.params;
    small, conv_lanes: SMALL_BATCH and CONV_LANES.
    """
    B = x.shape[0]
    F = conv_w.shape[0]
    xT = pack_input(x, stride, pad)
    featT = np.empty((F * Hp * Wp, B), x.dtype)
    arg = np.empty((F * Hp * Wp, B), np.int8)
    conv_pool(xT, conv_w, conv_b, Hp, Wp, featT, arg, small, conv_lanes)
    hT = np.empty((fc1_w.shape[0], B), x.dtype)
    dense(fc1_w, featT, fc1_b, True, hT, small)
    qT = np.empty((fc2_w.shape[0], B), x.dtype)
    dense(fc2_w, hT, fc2_b, False, qT, small)
    for b in range(B):
        for a in range(qT.shape[0]):
            q[b, a] = qT[a, b]
    return xT, featT, arg, hT



# --- the network, from Python ----------------------------------------------------------------
class KernelNet:
    """Forward and backward of conv -> max-pool -> dense ReLU -> dense (Sec. 3.1), one
    Numba call each, for QNetwork.

    Parameters are passed in on every call as the dict of QNetwork.params (names and
    layouts there; fc1's input is the pooled map flattened in NCHW order). The kernels
    allocate what they need; a `forward(..., train=True)` keeps its cache until the next
    forward: xT (C, s, s, Hqs + 1, Wqs, B), featT (F Hp Wp, B), arg (F Hp Wp, B) int8,
    hT (hidden, B).
    """

    def __init__(self, obs_shape: tuple[int, int, int], n_filters: int, k: int, stride: int,
                 pad: int, dtype):
        if k != 3:
            raise ValueError(f"the kernels implement the 3x3 convolution only, got k={k}")
        C, H, W = obs_shape
        Ho, Wo = (H + 2 * pad - k) // stride + 1, (W + 2 * pad - k) // stride + 1
        self.obs_shape, self.F, self.stride, self.pad = tuple(obs_shape), n_filters, stride, pad
        self.Hp, self.Wp, self.dtype = Ho // 2, Wo // 2, np.dtype(dtype)
        self._cache: tuple | None = None

    def forward(self, p: dict[str, np.ndarray], x: np.ndarray, out: np.ndarray | None = None,
                train: bool = False) -> np.ndarray:
        """Q(x) for x (B, C, H, W) -> (B, A), written into `out` if given (C-contiguous, the
        network's dtype). Keeps the cache for `backward` when train=True."""
        x = np.ascontiguousarray(x, self.dtype)
        shape = (len(x), p["fc2.w"].shape[0])
        q = out if (out is not None and out.flags.c_contiguous and out.dtype == self.dtype) \
            else np.empty(shape, self.dtype)
        cache = forward(x, p["conv.w"], p["conv.b"], p["fc1.w"], p["fc1.b"], p["fc2.w"],
                        p["fc2.b"], self.stride, self.pad, self.Hp, self.Wp, q, SMALL_BATCH,
                        CONV_LANES)
        self._cache = cache if train else None
        if out is not None and q is not out:
            out[...] = q
        return out if out is not None else q

    def backward(self, p: dict[str, np.ndarray], dq: np.ndarray) -> dict[str, np.ndarray]:
        """dL/dparams given dL/dQ (B, A) for the last `forward(..., train=True)`.

        Returns fresh arrays (the caller may keep them), keyed and ordered like `p`: a
        FlatArrays of one new buffer, laid out as QNetwork's parameters (Adam's flat step).
        """
        from refdop.nn.kernel_grad import backward

        if self._cache is None or dq.shape[0] != self._cache[0].shape[-1]:
            raise RuntimeError("KernelNet.backward needs the forward(train=True) of this batch")
        from refdop.nn.adam import FlatArrays

        grads = FlatArrays.tiling(np.empty(sum(a.size for a in p.values()), self.dtype),
                                  {name: a.shape for name, a in p.items()})
        backward(*self._cache, np.ascontiguousarray(dq, self.dtype), p["fc1.w"], p["fc2.w"],
                 self.Hp, self.Wp, grads["conv.w"], grads["conv.b"], grads["fc1.w"],
                 grads["fc1.b"], grads["fc2.w"], grads["fc2.b"])
        return grads
