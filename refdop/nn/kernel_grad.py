"""The Q-network's backward pass (Sec. 3.1, Eq. 1's gradients) as one Numba kernel.

It reads the cache of refdop/nn/kernel.py's `forward` (same layouts, described there)
and writes dL/dtheta for dL/dQ. The formulas are those of the reference layers'
backward functions (refdop/nn/layers.py); the loops vectorise over independent lanes,
without fastmath, so each sum is computed in the fixed order written here:

    dense   dw[o, :] = sum over the non-zero coefficients, in blocks of four
            ((c0 r0 + c1 r1) + (c2 r2 + c3 r3)), then the rest one by one
    conv    per lane (j, b), a sum over pairs of rows (`_taps_stride1`, `_taps`), then
            `lane_sum` over the lanes; db[f] is `lane_sum` over the pooled map
Each filter's dconv is the pooled gradient routed to its window's winner (the first
maximum, as recorded by the forward), so ties go where the reference sends them.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def lane_sum(a, n):
    """sum(a[:n]) by halving: a[i] += a[n - h + i] for i < h = n // 2, until one is left.

    Each halving is a vectorised loop; the order depends on n only. Overwrites a.
    """
    while n > 1:
        h = n // 2
        top = a[n - h:n]
        for i in range(h):
            a[i] += top[i]
        n -= h
    return a[0] if n == 1 else a[:0].sum()


@njit(cache=True, error_model="numpy")
def _nonzero(row, idx):
    """idx[:k] = the positions of the non-zero entries of row, in order; returns k."""
    k = 0
    for i in range(row.shape[0]):
        if row[i] != 0:
            idx[k] = i
            k += 1
    return k


@njit(cache=True, error_model="numpy")
def _axpy_rows(out, coef, rows, idx, k):
    """out[:] += sum_t coef[idx[t]] rows[idx[t], :] over t < k, in blocks of four terms:
    out += (c0 r0 + c1 r1) + (c2 r2 + c3 r3), then the last k % 4 one by one.

    Only the non-zero coefficients are listed in idx: a zero term adds exactly 0 (for
    finite rows), so skipping it changes no sum but the grouping of the others.
    """
    k4 = k - k % 4
    for t in range(0, k4, 4):
        i0, i1, i2, i3 = idx[t], idx[t + 1], idx[t + 2], idx[t + 3]
        c0, c1, c2, c3 = coef[i0], coef[i1], coef[i2], coef[i3]
        r0, r1, r2, r3 = rows[i0], rows[i1], rows[i2], rows[i3]
        for d in range(out.shape[0]):
            out[d] += (c0 * r0[d] + c1 * r1[d]) + (c2 * r2[d] + c3 * r3[d])
    for t in range(k4, k):
        c0, r0 = coef[idx[t]], rows[idx[t]]
        for d in range(out.shape[0]):
            out[d] += c0 * r0[d]


@njit(cache=True, error_model="numpy")
def backward(xT, featT, arg, hT, dq, fc1_w, fc2_w, Hp, Wp, gw, gb, g1w, g1b, g2w, g2b):
    """dL/dtheta from dL/dQ dq (B, A) and the cache of `forward`, into the gradients
    gw (F, C, 3, 3), gb (F,), g1w (hidden, D), g1b (hidden,), g2w (A, hidden), g2b (A,).

        dW2 = dQ^T h    db2 = sum_b dQ    dh = dQ W2 [h > 0]       (dense 2, ReLU)
        dW1 = dh^T feat db1 = sum_b dh    dfeat = dh W1            (dense 1)
        dconv = dfeat routed to each window's winner                (max-pool)
        dw[f, c, u, v] = sum_{i, j, b} dconv[f, i, j, b] xp[b, c, s i + u, s j + v]
        db[f] = sum_{i, j, b} dconv[f, i, j, b]                     (conv)

    Sums over the batch run in sample order, skipping exact zeros of dQ and dh (at most
    one non-zero per row of dQ for Eq. 1; dh is 0 wherever the ReLU is off).
    """
    B, A = dq.shape
    Hd, D = fc1_w.shape
    dt = xT.dtype
    # dense 2 and the ReLU: sample b's non-zero dQ entries, one by one
    g2w[:] = 0
    g2b[:] = 0
    h = np.ascontiguousarray(hT.T)  # (B, hidden)
    dh = np.zeros((B, Hd), dt)
    for b in range(B):
        hb, dhb = h[b], dh[b]
        for a in range(A):
            g = dq[b, a]
            if g != 0:
                g2b[a] += g
                ga, wa = g2w[a], fc2_w[a]
                for o in range(Hd):
                    ga[o] += g * hb[o]
                for o in range(Hd):
                    dhb[o] += g * wa[o]
        for o in range(Hd):
            if not hb[o] > 0:  # ReLU'(z) = [z > 0], and h > 0 exactly where z > 0
                dhb[o] = 0
    # dense 1: dW1[o] = sum_b dh[b, o] feat[b], dfeat[b] = sum_o dh[b, o] W1[o]
    feat = np.ascontiguousarray(featT.T)  # (B, D)
    dhT = np.ascontiguousarray(dh.T)  # (hidden, B)
    idx = np.empty(max(B, Hd), np.int64)
    g1w[:] = 0
    for o in range(Hd):
        g1b[o] = 0
        for b in range(B):
            g1b[o] += dhT[o, b]
        _axpy_rows(g1w[o], dhT[o], feat, idx, _nonzero(dhT[o], idx))
    dfeat = np.zeros((B, D), dt)
    for b in range(B):
        _axpy_rows(dfeat[b], dh[b], fc1_w, idx, _nonzero(dh[b], idx))
    _conv_pool_backward(xT, np.ascontiguousarray(dfeat.T), arg, Hp, Wp, gw, gb)


@njit(cache=True, error_model="numpy")
def _conv_pool_backward(xT, dpoolT, arg, Hp, Wp, gw, gb):
    """The conv's gradients from dL/dpooled dpoolT (F Hp Wp, B) and the winners arg.

    Per filter f, dconv (the pool's backward) is laid out in the forward's lanes
    (i, j, b), zero off the winners and in the unused columns (with two zero rows above
    and below); the lanes then accumulate dconv * input (`_taps_stride1`, `_taps`) and
    `lane_sum` adds them up.
    """
    _, s, _, Hq1, Wqs, B = xT.shape
    F, C = gw.shape[0], gw.shape[1]
    RB = Wqs * B
    Ho2 = 2 * Hp
    xf = xT.reshape(xT.size)
    g = np.empty((Ho2 + 4) * RB, xT.dtype)  # rows -2 .. Ho2 + 1 of dconv
    acc = np.empty((3, 3, RB), xT.dtype)
    n_map = Hp * Wp * B
    for f in range(F):
        block = dpoolT[f * Hp * Wp:(f + 1) * Hp * Wp].reshape(n_map).copy()
        gb[f] = lane_sum(block, n_map)
        g[:] = 0
        for ip in range(Hp):
            for jp in range(Wp):
                d = (f * Hp + ip) * Wp + jp
                for b in range(B):
                    o = int(arg[d, b])  # not int8 arithmetic (in plain Python it would wrap)
                    g[((2 * ip + 2 + o // 2) * Wqs + 2 * jp + o % 2) * B + b] = dpoolT[d, b]
        for c in range(C):
            acc[:] = 0
            if s == 1:
                _taps_stride1(xf[c * Hq1 * RB:(c + 1) * Hq1 * RB], g, acc, Ho2, RB, B)
            else:
                _taps(xf, g[2 * RB:], acc, c, s, Hq1 * RB, Ho2, RB, B)
            for u in range(3):
                for v in range(3):
                    gw[f, c, u, v] = lane_sum(acc[u, v], RB)


@njit(cache=True, error_model="numpy")
def _taps_stride1(xc, g, acc, Ho2, RB, B):
    """acc[u, v, n] = sum_i g[i, n] x[i + u, n + v B] at stride 1 (lanes n = (j, b)).

    Input rows r, r + 1 at a time serve all three kernel rows u (conv rows r - u and
    r + 1 - u), so each input lane is loaded once per channel: per lane,
    acc[u, v] += g[r - u] x[r, v] + g[r + 1 - u] x[r + 1, v]. g has two zero rows above
    conv row 0 and two below the last (g[i] is its row i + 2).
    """
    a00, a01, a02 = acc[0, 0], acc[0, 1], acc[0, 2]
    a10, a11, a12 = acc[1, 0], acc[1, 1], acc[1, 2]
    a20, a21, a22 = acc[2, 0], acc[2, 1], acc[2, 2]
    for r in range(0, Ho2 + 2, 2):  # every input row a tap of a pooled conv row reads
        p, q = r * RB, (r + 1) * RB
        x0, x1, x2 = xc[p:p + RB], xc[p + B:p + B + RB], xc[p + 2 * B:]
        y0, y1, y2 = xc[q:q + RB], xc[q + B:q + B + RB], xc[q + 2 * B:]
        g2, g1 = g[r * RB:(r + 1) * RB], g[(r + 1) * RB:(r + 2) * RB]  # conv rows r-2, r-1
        g0, gn = g[(r + 2) * RB:(r + 3) * RB], g[(r + 3) * RB:(r + 4) * RB]  # r, r + 1
        for n in range(RB):
            h2, h1, h0, hn = g2[n], g1[n], g0[n], gn[n]
            t, w = x0[n], y0[n]
            a00[n] += h0 * t + hn * w
            a10[n] += h1 * t + h0 * w
            a20[n] += h2 * t + h1 * w
            t, w = x1[n], y1[n]
            a01[n] += h0 * t + hn * w
            a11[n] += h1 * t + h0 * w
            a21[n] += h2 * t + h1 * w
            t, w = x2[n], y2[n]
            a02[n] += h0 * t + hn * w
            a12[n] += h1 * t + h0 * w
            a22[n] += h2 * t + h1 * w


@njit(cache=True, error_model="numpy")
def _taps(xf, g, acc, c, s, plane, Ho2, RB, B):
    """acc[u, v, n] = sum_i g[i, n] xp[s i + u, s j + v] at any stride, two conv rows at a
    time: acc[u, v] += g[i] x_i + g[i + 1] x_i+1, with x_i tap (u, v)'s run for row i."""
    for u in range(3):
        a0, a1, a2 = acc[u, 0], acc[u, 1], acc[u, 2]
        row = (c * s + u % s) * s * plane + (u // s) * RB  # tap (u, 0) at conv row 0
        e1 = (1 % s) * plane + (1 // s) * B  # from v = 0 to v = 1
        e2 = (2 % s) * plane + (2 // s) * B
        for i in range(0, Ho2, 2):
            p0, q0 = row + i * RB, row + (i + 1) * RB
            gi, gj = g[i * RB:(i + 1) * RB], g[(i + 1) * RB:(i + 2) * RB]
            xa0, xa1, xa2 = xf[p0:p0 + RB], xf[p0 + e1:p0 + e1 + RB], xf[p0 + e2:]
            xb0, xb1, xb2 = xf[q0:q0 + RB], xf[q0 + e1:q0 + e1 + RB], xf[q0 + e2:]
            for n in range(RB):
                ga, gc = gi[n], gj[n]
                a0[n] += ga * xa0[n] + gc * xb0[n]
                a1[n] += ga * xa1[n] + gc * xb1[n]
                a2[n] += ga * xa2[n] + gc * xb2[n]
