"""Adam (Kingma & Ba 2015, Algorithm 1), the optimiser of Sec. 3.1, in place on NumPy arrays.

Sec. 3.1: "The optimization is performed using an Adam optimizer with a learning rate
alpha selected according to the task" (alpha = 0.15, 0.2 for the handover; Sec. 4).
Reference: D. P. Kingma, J. Ba, "Adam: A Method for Stochastic Optimization", ICLR 2015,
https://arxiv.org/abs/1412.6980, Algorithm 1.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from refdop.errors import RefdopError


def _number(name: str, v, lo: float, hi: float | None, lo_open: bool, hi_open: bool) -> float:
    ok = (not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
          and (v > lo if lo_open else v >= lo)
          and (hi is None or (v < hi if hi_open else v <= hi)))
    if not ok:
        rng = (f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
               if hi is not None else f"{'>' if lo_open else '>='} {lo:g}")
        raise RefdopError(f"{name} must be a number {'in ' if hi is not None else ''}{rng}, "
                          f"got {v!r}")
    return float(v)


class Adam:
    """Adam with bias correction, Kingma & Ba 2015, Algorithm 1.

    For every parameter array theta, with gradient g_t at step t = 1, 2, ...:

        m_t     = beta1 * m_{t-1} + (1 - beta1) * g_t       biased 1st moment (mean) estimate
        v_t     = beta2 * v_{t-1} + (1 - beta2) * g_t^2     biased 2nd raw moment estimate
        m_hat_t = m_t / (1 - beta1^t)                       bias correction: m_0 = v_0 = 0
        v_hat_t = v_t / (1 - beta2^t)                       bias the early estimates to 0
        theta_t = theta_{t-1} - alpha * m_hat_t / (sqrt(v_hat_t) + eps)

    At t = 1, m_hat = g and v_hat = g^2, so theta moves by -alpha * g / (|g| + eps),
    i.e. -alpha * sign(g): Adam's step is about alpha whatever the gradient's scale.

    `step` computes the last three lines in the equivalent order that Kingma & Ba give
    at the end of their Sec. 2, alpha_t = alpha sqrt(1 - beta2^t) / (1 - beta1^t) and
    theta_t = theta_{t-1} - alpha_t m_t / (sqrt(v_t) + eps sqrt(1 - beta2^t)), in place,
    with `adam_update` (one pass; once over QNetwork's single parameter buffer).
    `step_reference` is the same update as NumPy array operations, the readable twin:
    both round the same operations in the same order, so they agree bit for bit.

    Parameters
    ----------
    params : dict name -> ndarray, updated in place by `step` (e.g. QNetwork.params).
    lr : alpha, > 0.
    beta1, beta2 : moment decays in [0, 1).
    eps : > 0, added to sqrt(v_hat) (outside the square root, as Algorithm 1).
    grad_clip : 0 (default) turns it off. If > 0 and the global norm
        ||g|| = sqrt(sum over all arrays of sum(g^2)) exceeds it, every gradient is
        scaled by grad_clip / ||g|| before the update (Pascanu et al. 2013).
        Not in the paper; a guard against exploding TD errors, off by default.

    Attributes
    ----------
    t : int, the number of steps taken.
    m, v : dict name -> ndarray (like params), m_t and v_t (views of one buffer each
        when params are views of one buffer, as QNetwork.params are).
    """

    def __init__(self, params: dict[str, np.ndarray], lr: float, beta1: float = 0.9,
                 beta2: float = 0.999, eps: float = 1e-8, grad_clip: float = 0.0):
        if not isinstance(params, dict) or not params or not all(
                isinstance(p, np.ndarray) and np.issubdtype(p.dtype, np.floating)
                for p in params.values()):
            raise RefdopError("params must be a non-empty dict of float ndarrays "
                              "(e.g. QNetwork.params)")
        self.params = params
        self.lr = _number("lr", lr, 0.0, None, True, False)
        self.beta1 = _number("beta1", beta1, 0.0, 1.0, False, True)
        self.beta2 = _number("beta2", beta2, 0.0, 1.0, False, True)
        self.eps = _number("eps", eps, 0.0, None, True, False)
        self.grad_clip = _number("grad_clip", grad_clip, 0.0, None, False, False)
        if self.eps_underflows():
            dt = max((p.dtype for p in params.values()), key=lambda d: np.finfo(d).tiny)
            raise RefdopError(f"eps (config key adam_eps) = {self.eps!r} is too small for "
                              f"{dt} parameters: eps sqrt(1 - beta2) rounds to 0, and 0/0 = "
                              f"nan for a zero gradient; use adam_eps >= "
                              f"{self.smallest_eps(dt):.2g}")
        self.t = 0
        self._flat = params.flat if isinstance(params, FlatArrays) else None  # theta, or None
        if self._flat is not None:
            shapes = {k: p.shape for k, p in params.items()}
            self.m = FlatArrays.tiling(np.zeros_like(self._flat), shapes)
            self.v = FlatArrays.tiling(np.zeros_like(self._flat), shapes)
        else:
            self.m = {k: np.zeros_like(p) for k, p in params.items()}
            self.v = {k: np.zeros_like(p) for k, p in params.items()}

    def eps_underflows(self) -> bool:
        """Whether eps_hat = eps sqrt(1 - beta2^t) rounds to 0 in some parameter's dtype at
        t = 1 (its smallest), so that sqrt(v_hat) + eps_hat can be 0."""
        eps_hat = self.eps * math.sqrt(1.0 - self.beta2)
        return any(np.asarray(eps_hat, p.dtype) == 0 for p in self.params.values())

    def smallest_eps(self, dtype) -> float:
        """The smallest eps whose eps sqrt(1 - beta2) is a positive number of `dtype`."""
        return float(np.finfo(dtype).smallest_subnormal) / math.sqrt(1.0 - self.beta2)

    def global_norm(self, grads: dict[str, np.ndarray]) -> float:
        """||g|| = sqrt(sum_k sum(g_k^2)) over all gradient arrays."""
        return math.sqrt(sum(float(np.dot(g.ravel(), g.ravel())) for g in grads.values()))

    def _scalars(self, grads: dict[str, np.ndarray]) -> tuple[float, ...]:
        """Check grads; t += 1; the step's scalars (b1, c1, b2, r2, eps_hat, alpha_t)."""
        if grads.keys() != self.params.keys():
            raise RefdopError(f"grads must have the keys of params ({', '.join(self.params)}),"
                              f" got {', '.join(grads)}")
        for k, p in self.params.items():
            if grads[k].shape != p.shape:
                raise RefdopError(f"grad {k} has shape {grads[k].shape}, expected {p.shape}")
        scale = 1.0
        if self.grad_clip > 0:
            norm = self.global_norm(grads)
            if norm > self.grad_clip:
                scale = self.grad_clip / norm
        self.t += 1
        b1, b2, t = self.beta1, self.beta2, self.t
        # Kingma & Ba, end of Sec. 2: the same update with the bias corrections folded into
        # two scalars, alpha_t = alpha sqrt(1 - beta2^t) / (1 - beta1^t) and
        # eps_hat = eps sqrt(1 - beta2^t), saves two passes over every array:
        #   alpha m_hat / (sqrt(v_hat) + eps) == alpha_t m_t / (sqrt(v_t) + eps_hat)
        sqrt_bias2 = math.sqrt(1.0 - b2 ** t)
        alpha_t = self.lr * sqrt_bias2 / (1.0 - b1 ** t)
        eps_hat = self.eps * sqrt_bias2
        # the clip's scale folded into g_t: (1 - beta1) g_t and sqrt(1 - beta2) g_t
        return b1, (1.0 - b1) * scale, b2, math.sqrt(1.0 - b2) * scale, eps_hat, alpha_t

    def step(self, grads: dict[str, np.ndarray]) -> None:
        """One Adam update of every parameter array, in place (Algorithm 1's loop body).

        Overflow is not checked here: train_steps checks the parameters it trains."""
        scalars = self._scalars(grads)
        flat, g_flat = self._flat, getattr(grads, "flat", None)
        if (flat is not None and self.params.flat is flat and g_flat is not None
                and g_flat.dtype == flat.dtype and self.m.flat is not None
                and self.v.flat is not None):
            adam_update(flat, g_flat, self.m.flat, self.v.flat, np.array(scalars, flat.dtype))
            return
        for k, theta in self.params.items():
            g, m, v = grads[k], self.m[k], self.v[k]
            if theta.flags.c_contiguous and g.dtype == theta.dtype:
                adam_update(theta.reshape(-1), np.ascontiguousarray(g).reshape(-1),
                            m.reshape(-1), v.reshape(-1), np.array(scalars, theta.dtype))
            else:
                _reference_update(theta, g, m, v, scalars)

    def step_reference(self, grads: dict[str, np.ndarray]) -> None:
        """`step` as NumPy array operations, one array at a time (the same bits)."""
        scalars = self._scalars(grads)
        for k, theta in self.params.items():
            _reference_update(theta, grads[k], self.m[k], self.v[k], scalars)


def _reference_update(theta, g, m, v, scalars) -> None:
    """One array's update as NumPy operations (`out=`: the arrays' dtype throughout), in
    the order of `adam_update`."""
    b1, c1, b2, r2, eps_hat, alpha_t = scalars
    tmp = np.empty_like(theta)
    # m_t = beta1 m_{t-1} + (1 - beta1) g_t
    m *= b1
    np.multiply(g, c1, out=tmp)
    m += tmp
    # v_t = beta2 v_{t-1} + (1 - beta2) g_t^2, as (sqrt(1 - beta2) g_t)^2
    v *= b2
    np.multiply(g, r2, out=tmp)
    np.multiply(tmp, tmp, out=tmp)
    v += tmp
    # theta_t = theta_{t-1} - alpha_t m_t / (sqrt(v_t) + eps_hat)
    np.sqrt(v, out=tmp)
    tmp += eps_hat
    np.divide(m, tmp, out=tmp)
    tmp *= alpha_t
    theta -= tmp


@njit(cache=True, error_model="numpy")
def adam_update(theta, g, m, v, scalars):
    """Adam on flat arrays, in place, with the scalars of Adam._scalars, (b1, c1, b2, r2,
    eps_hat, alpha_t), as an array of the arrays' dtype (as NumPy casts a Python float):

        m = b1 m + c1 g       v = b2 v + (r2 g)^2       theta -= (m / (sqrt(v) + eps_hat)) alpha_t

    Each operation rounds once, in this order (no fused multiply-add: Numba without
    fastmath), as `_reference_update`'s NumPy operations do.
    """
    b1, c1, b2, r2, eps_hat, alpha_t = (scalars[0], scalars[1], scalars[2], scalars[3],
                                        scalars[4], scalars[5])
    for i in range(theta.shape[0]):
        gi = g[i]
        mi = m[i] * b1 + gi * c1
        ri = gi * r2
        vi = v[i] * b2 + ri * ri
        m[i] = mi
        v[i] = vi
        theta[i] = theta[i] - (mi / (np.sqrt(vi) + eps_hat)) * alpha_t


class FlatArrays(dict):
    """A dict whose arrays tile one 1-D buffer, `flat`, in order (consecutive C-contiguous
    views): QNetwork.params, KernelNet's gradients, Adam's m and v. Adam then updates the
    buffer in one pass.

    Rebinding an entry to another array, adding or removing one forgets the buffer (flat
    becomes None), since the values may no longer tile it; changing the arrays in place
    (`params[k] += x` included) keeps it.
    """

    def __init__(self, flat: np.ndarray | None, arrays: dict[str, np.ndarray]):
        super().__init__(arrays)
        self.flat = flat

    @classmethod
    def tiling(cls, flat: np.ndarray, shapes: dict[str, tuple[int, ...]]) -> FlatArrays:
        """Views of `flat` (1-D, C-contiguous) with these shapes, in order, covering it."""
        views, at = {}, 0
        for k, shape in shapes.items():
            size = math.prod(shape)
            views[k] = flat[at:at + size].reshape(shape)
            at += size
        if at != flat.size:
            raise ValueError(f"shapes of {at} elements do not tile a buffer of {flat.size}")
        return cls(flat, views)

    def __reduce__(self):
        # Pickle and deepcopy rebuild the views of one buffer (by default they would copy
        # the buffer and each view apart, and the views would no longer tile it).
        if self.flat is None:
            return (FlatArrays, (None, dict(self)))
        return (FlatArrays.tiling, (self.flat, {k: v.shape for k, v in self.items()}))

    def _forget(self, name: str, *args, **kwargs):
        self.flat = None
        return getattr(super(), name)(*args, **kwargs)

    def __setitem__(self, key, value):
        if self.get(key) is value:  # `params[k] += x` rebinds the array to itself
            return None
        return self._forget("__setitem__", key, value)

    def __delitem__(self, *a):
        return self._forget("__delitem__", *a)

    def __ior__(self, *a):
        return self._forget("__ior__", *a)

    def pop(self, *a):
        return self._forget("pop", *a)

    def popitem(self):
        return self._forget("popitem")

    def clear(self):
        return self._forget("clear")

    def update(self, *a, **kw):
        return self._forget("update", *a, **kw)

    def setdefault(self, *a):
        return self._forget("setdefault", *a)
