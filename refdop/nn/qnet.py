"""Q_theta, the deep convolutional Q-network of DOP (Sec. 3.1) and its loss (Eq. 1).

Sec. 3.1: "a convolutional layer, followed by a max pooling operator and two fully
connected layers, one with ReLU activations, the other linear. The input of the
network is an image capturing the state of the environment, and its output is the
Q value for each action."

    obs (B, C, H, W) -> conv 3x3, pad 1, stride s, F filters -> max-pool 2x2
        -> flatten (B, F Hp Wp) -> dense + ReLU (hidden) -> dense (A) = Q(s, .)

The paper gives no layer sizes; the defaults (F = 8, hidden = 64) are refdop's.
There is no ReLU after the convolution: the paper lists none there.

Eq. 1 minimises l2(r_{t+1} + gamma max_a' Q(s_{t+1}, a'), Q(s_t, a_t)) over D^{0:i}.
refdop's loss for a mini-batch of B transitions (`l2_td_loss`):

    L = 1/(2B) sum_b (Q(s_b, a_b) - y_b)^2
    y_b = r_b + gamma max_a' Qt(s'_b, a')     s'_b not terminal
    y_b = r_b / (1 - gamma)                   s'_b terminal, terminal="absorbing"
    y_b = r_b                                 s'_b terminal, terminal="mask"

Qt is a frozen target network when one is given (the DQN baseline), else Q itself;
y is a constant either way (no gradient flows through it).
"""

from __future__ import annotations

import math

import numpy as np

from refdop.checks import number_in, positive_int
from refdop.errors import RefdopError
from refdop.nn.adam import FlatArrays
from refdop.nn.kernel import KernelNet
from refdop.nn.layers import (
    conv2d_backward,
    conv2d_forward,
    dense_backward,
    dense_forward,
    maxpool2x2_backward,
    maxpool2x2_forward,
    relu_backward,
    relu_forward,
)
from refdop.values import TERMINAL_MODES, terminal_target

#: Parameter names, in the order of initialisation and of checkpoints.
PARAM_NAMES = ("conv.w", "conv.b", "fc1.w", "fc1.b", "fc2.w", "fc2.b")
KERNEL = 3  # Sec. 3.1 gives no size; 3x3 with padding 1 keeps H and W at stride 1
PAD = 1
INFER_CHUNK = 64  # q_values runs larger batches in chunks: as fast per row as 256, 1/4 the buffers


def default_conv_stride(obs_shape: tuple[int, int, int]) -> int:
    """1 for images up to 32x32 (at 32x32: 8 x 16 x 16 = 2048 pooled features); 2 from 64x64.

    A stride-2 conv on 64x64 keeps the pooled map at 16 x 16, so the network and its
    cost are those of the 32x32 one (139,341 parameters with F=8, hidden=64, A=125);
    the 3x3 windows at stride 2 still overlap, so no pixel is skipped.
    """
    return 2 if min(obs_shape[1], obs_shape[2]) >= 64 else 1


def param_shapes(obs_shape: tuple[int, int, int], n_actions: int, conv_filters: int,
                 hidden: int, conv_stride: int) -> dict[str, tuple[int, ...]]:
    """The shape of every parameter (layouts in QNetwork's docstring)."""
    C, H, W = obs_shape
    Ho, Wo = (H + 2 * PAD - KERNEL) // conv_stride + 1, (W + 2 * PAD - KERNEL) // conv_stride + 1
    D = conv_filters * (Ho // 2) * (Wo // 2)
    return {"conv.w": (conv_filters, C, KERNEL, KERNEL), "conv.b": (conv_filters,),
            "fc1.w": (hidden, D), "fc1.b": (hidden,),
            "fc2.w": (n_actions, hidden), "fc2.b": (n_actions,)}


def l2_td_loss(q: np.ndarray, actions: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
    """Eq. 1, Sec. 3.1: the L2 TD loss of a mini-batch and its gradient dL/dQ.

        L = 1/(2B) sum_b (Q[b, a_b] - y_b)^2
        dL/dQ[b, a] = (Q[b, a_b] - y_b) / B  if a == a_b else 0

    Parameters
    ----------
    q : ndarray, shape (B, A), Q(s_b, .)
    actions : int ndarray, shape (B,), a_b
    y : float64 ndarray, shape (B,), the TD targets (constants)

    Returns
    -------
    loss : float (summed in float64)
    dq : ndarray, shape (B, A), dtype of q
    """
    B = len(y)
    rows = np.arange(B)
    diff = q[rows, actions].astype(np.float64) - y
    dq = np.zeros_like(q)
    dq[rows, actions] = diff / B
    return 0.5 * float(diff @ diff) / B, dq


def td_targets_from_q(rewards: np.ndarray, terminals: np.ndarray, next_q: np.ndarray,
                      gamma: float, terminal: str = "absorbing") -> np.ndarray:
    """Eq. 1's regression targets, given Qt(s'_b, .) (module docstring):

        y_b = r_b + gamma max_a' next_q[b, a']    s'_b not terminal
        y_b = r_b / (1 - gamma)                   s'_b terminal, terminal="absorbing"
        y_b = r_b                                 s'_b terminal, terminal="mask"

    Parameters
    ----------
    rewards : real (B,); terminals : bool (B,); next_q : float (B, A), Qt(s'_b, .)
    gamma : discount in [0, 1); terminal : "absorbing" or "mask"

    Returns
    -------
    y : float64 ndarray, shape (B,) (the max is taken in next_q's dtype, then widened)
    """
    r = np.asarray(rewards, np.float64)
    bootstrap = r + gamma * np.asarray(next_q).max(axis=1).astype(np.float64)
    return np.where(np.asarray(terminals, bool), terminal_target(r, gamma, terminal), bootstrap)


def reference_forward(params: dict[str, np.ndarray], x: np.ndarray,
                      stride: int) -> tuple[np.ndarray, tuple]:
    """The network composed from the reference layers (layers.py): Q(x) (B, A) and a cache.

    Slower than QNetwork's kernels (kernel.py), written to be read and to test them against.
    """
    y1, c1 = conv2d_forward(x, params["conv.w"], params["conv.b"], stride, PAD)
    y2, c2 = maxpool2x2_forward(y1)
    y3, c3 = dense_forward(y2.reshape(len(x), -1), params["fc1.w"], params["fc1.b"])
    y4, c4 = relu_forward(y3)
    q, c5 = dense_forward(y4, params["fc2.w"], params["fc2.b"])
    return q, (c1, c2, c3, c4, c5, y2.shape)


def reference_backward(dq: np.ndarray, cache: tuple) -> dict[str, np.ndarray]:
    """Gradients of `reference_forward`'s parameters given dL/dQ (B, A)."""
    c1, c2, c3, c4, c5, pooled_shape = cache
    d4, g2 = dense_backward(dq, c5)
    d3, _ = relu_backward(d4, c4)
    d2, g1 = dense_backward(d3, c3)
    d1, _ = maxpool2x2_backward(d2.reshape(pooled_shape), c2)
    _, g0 = conv2d_backward(d1, c1)
    return {"conv.w": g0["w"], "conv.b": g0["b"], "fc1.w": g1["w"], "fc1.b": g1["b"],
            "fc2.w": g2["w"], "fc2.b": g2["b"]}


_positive_int = positive_int


def _float_dtype(dtype) -> np.dtype:
    try:
        dt = np.dtype(dtype)
    except TypeError:
        dt = None
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise RefdopError(f"dtype must be float32 or float64, got {dtype!r}")
    return dt


class QNetwork:
    """Q_theta(s, .) of Sec. 3.1: conv -> max-pool 2x2 -> dense ReLU -> dense linear.

    Parameters (keyword only)
    ----------
    obs_shape : (C, H, W) of the input images (values in [0, 1]).
    n_actions : A, one Q value per action.
    conv_filters : F, filters of the 3x3 convolution (padding 1). Default 8.
    hidden : units of the dense ReLU layer. Default 64.
    dtype : float32 (default) or float64 (for gradient checks).
    rng : numpy Generator for the initial weights (required; nothing else is random).
    conv_stride : stride of the convolution; None picks `default_conv_stride(obs_shape)`:
        1 up to 32x32, 2 from 64x64.

    Attributes
    ----------
    params : dict name -> ndarray, updated in place by the optimiser (never rebound); a
      FlatArrays, the arrays being views of one buffer in this order:
        conv.w (F, C, 3, 3), conv.b (F,)            cross-correlation, NCHW
        fc1.w (hidden, F Hp Wp), fc1.b (hidden,)    input = pooled map flattened (f, i, j)
        fc2.w (A, hidden), fc2.b (A,)               PyTorch Linear layout, y = x @ w.T + b
      with Hp = Ho // 2, Ho = (H + 2 - 3) // stride + 1. At 1x32x32, F=8, hidden=64,
      A=125 that is 80 + 131,136 + 8,125 = 139,341 parameters (the same at 1x64x64,
      stride 2).

    Initialisation (seeded from `rng`, drawn in float64 then cast, in the order
    conv.w, fc1.w, fc2.w): He normal w ~ N(0, 2 / fan_in) for conv.w (fan_in = 9C; the
    max-pool passes on the largest of four responses, like a ReLU it is not
    variance-preserving) and for fc1.w (the ReLU layer, fan_in = F Hp Wp); LeCun normal
    N(0, 1 / fan_in) for the linear output fc2.w (fan_in = hidden); biases 0.
    """

    def __init__(self, *, obs_shape: tuple[int, int, int], n_actions: int,
                 conv_filters: int = 8, hidden: int = 64, dtype=np.float32,
                 rng: np.random.Generator, conv_stride: int | None = None):
        if not isinstance(rng, np.random.Generator):
            raise RefdopError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self._setup(obs_shape, n_actions, conv_filters, hidden, conv_stride, dtype)
        for name, shape in self.shapes.items():
            if name.endswith(".b"):
                self._params[name][...] = 0
                continue
            fan_in = int(np.prod(shape[1:]))
            std = np.sqrt((1.0 if name == "fc2.w" else 2.0) / fan_in)
            self._params[name][...] = (rng.standard_normal(shape) * std).astype(self.dtype)

    def _setup(self, obs_shape, n_actions, conv_filters, hidden, conv_stride, dtype) -> None:
        """Validate the architecture; allocate the parameter buffer; set up the kernels."""
        if (not isinstance(obs_shape, (tuple, list)) or len(obs_shape) != 3
                or any(isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 1
                       for d in obs_shape)):
            raise RefdopError(f"obs_shape must be (C, H, W) of positive integers, "
                              f"got {obs_shape!r}")
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.n_actions = _positive_int("n_actions", n_actions)
        self.conv_filters = _positive_int("conv_filters", conv_filters)
        self.hidden = _positive_int("hidden", hidden)
        self.conv_stride = (default_conv_stride(self.obs_shape) if conv_stride is None
                            else _positive_int("conv_stride", conv_stride))
        self.dtype = _float_dtype(dtype)
        _, H, W = self.obs_shape
        Ho = (min(H, W) + 2 * PAD - KERNEL) // self.conv_stride + 1
        if Ho < 2:
            raise RefdopError(f"obs_shape {self.obs_shape} is too small for a 3x3 conv at "
                              f"stride {self.conv_stride} and a 2x2 max-pool (need H, W >= "
                              f"{self.conv_stride + 1})")
        self.shapes = param_shapes(self.obs_shape, self.n_actions, self.conv_filters,
                                   self.hidden, self.conv_stride)
        # All parameters are views of one buffer (in PARAM_NAMES order): Adam updates it in
        # one pass, and the gradients of KernelNet.backward share its layout.
        flat = np.empty(sum(math.prod(s) for s in self.shapes.values()), self.dtype)
        self._params = FlatArrays.tiling(flat, {k: self.shapes[k] for k in PARAM_NAMES})
        args = (self.obs_shape, self.conv_filters, KERNEL, self.conv_stride, PAD, self.dtype)
        self._infer, self._train = KernelNet(*args), KernelNet(*args)

    @classmethod
    def from_params(cls, params: dict[str, np.ndarray], *, obs_shape: tuple[int, int, int],
                    n_actions: int, conv_filters: int, hidden: int, conv_stride: int,
                    dtype=np.float32) -> QNetwork:
        """A network with copies of `params` (checked: names, shapes, dtype, finite)."""
        net = cls.__new__(cls)
        net._setup(obs_shape, n_actions, conv_filters, hidden, conv_stride, dtype)
        if set(params) != set(PARAM_NAMES):
            missing = sorted(set(PARAM_NAMES) - set(params))
            extra = sorted(set(params) - set(PARAM_NAMES))
            raise RefdopError(f"params must be exactly {', '.join(PARAM_NAMES)}; "
                              f"missing {missing}, unknown {extra}")
        for name in PARAM_NAMES:
            a = np.asarray(params[name])
            if a.shape != net.shapes[name]:
                raise RefdopError(f"param {name} has shape {a.shape}, "
                                  f"expected {net.shapes[name]}")
            if a.dtype != net.dtype:
                raise RefdopError(f"param {name} has dtype {a.dtype}, expected {net.dtype}")
            if not np.isfinite(a).all():
                raise RefdopError(f"param {name} contains nan or inf")
            net._params[name][...] = a
        return net

    @property
    def params(self) -> dict[str, np.ndarray]:
        return self._params

    @property
    def n_params(self) -> int:
        return sum(p.size for p in self._params.values())

    def copy(self) -> QNetwork:
        """An independent deep copy (own parameters and buffers): e.g. a frozen target."""
        return QNetwork.from_params(self._params, obs_shape=self.obs_shape,
                                    n_actions=self.n_actions, conv_filters=self.conv_filters,
                                    hidden=self.hidden, conv_stride=self.conv_stride,
                                    dtype=self.dtype)

    def __repr__(self) -> str:
        return (f"QNetwork(obs_shape={self.obs_shape}, n_actions={self.n_actions}, "
                f"conv_filters={self.conv_filters}, hidden={self.hidden}, "
                f"conv_stride={self.conv_stride}, dtype={self.dtype.name}, "
                f"n_params={self.n_params})")

    # --- Q values ------------------------------------------------------------------------------
    def _check_obs(self, obs, what: str = "obs") -> np.ndarray:
        obs = np.asarray(obs)
        if obs.ndim != 4 or obs.shape[1:] != self.obs_shape:
            raise RefdopError(f"{what} must have shape (B, {', '.join(map(str, self.obs_shape))})"
                              f", got {obs.shape}")
        if not np.issubdtype(obs.dtype, np.floating):
            raise RefdopError(f"{what} must be floats in [0, 1] (to_float_obs of the uint8 "
                              f"image), got dtype {obs.dtype}")
        return obs

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Sec. 3.1: Q_theta(s, a) for every action a, for a batch of images of states s.

        Each row depends on its own image and the weights only: the same bits whatever
        batch (size, position, chunk) it is computed in (refdop/nn/kernel.py).

        Parameters
        ----------
        obs : float ndarray, shape (B, C, H, W), B >= 0 (cast to the network's dtype)

        Returns
        -------
        q : ndarray, shape (B, A), the network's dtype; a fresh array
        """
        obs = self._check_obs(obs)
        if 0 < len(obs) <= INFER_CHUNK:
            return self._infer.forward(self._params, obs)
        q = np.empty((len(obs), self.n_actions), self.dtype)
        for start in range(0, len(obs), INFER_CHUNK):
            stop = start + INFER_CHUNK
            self._infer.forward(self._params, obs[start:stop], out=q[start:stop])
        return q

    # --- Eq. 1 ---------------------------------------------------------------------------------
    def _check_batch(self, batch, gamma: float, terminal: str, target_net) -> None:
        number_in("gamma", gamma, 0.0, 1.0, hi_open=True)
        if terminal not in TERMINAL_MODES:
            raise RefdopError(f"terminal must be one of 'absorbing', 'mask', got {terminal!r}")
        if target_net is not None and (
                not isinstance(target_net, QNetwork) or target_net.obs_shape != self.obs_shape
                or target_net.n_actions != self.n_actions):
            raise RefdopError(f"target_net must be a QNetwork with obs_shape {self.obs_shape} "
                              f"and {self.n_actions} actions, got {target_net!r}")
        B = len(batch.actions)
        for name in ("obs", "rewards", "next_obs", "terminals"):
            if len(getattr(batch, name)) != B:
                raise RefdopError(f"batch.{name} has {len(getattr(batch, name))} rows, "
                                  f"batch.actions has {B}")
        a = np.asarray(batch.actions)
        if not np.issubdtype(a.dtype, np.integer) or (B and (a.min() < 0
                                                             or a.max() >= self.n_actions)):
            raise RefdopError(f"batch.actions must be integers in [0, {self.n_actions - 1}], "
                              f"got {a.dtype} in [{a.min() if B else '-'}, "
                              f"{a.max() if B else '-'}]")

    def td_targets(self, batch, gamma: float, terminal: str = "absorbing",
                   target_net: QNetwork | None = None) -> np.ndarray:
        """Eq. 1's regression targets y_b (module docstring), constants for the loss.

        Parameters
        ----------
        batch : refdop.nn.batch.Batch (next_obs (B, C, H, W), rewards (B,), terminals (B,))
        gamma : discount in [0, 1)
        terminal : "absorbing" (y = r / (1 - gamma) at a terminal s') or "mask" (y = r)
        target_net : Qt; None uses this network

        Returns
        -------
        y : float64 ndarray, shape (B,)
        """
        self._check_batch(batch, gamma, terminal, target_net)
        qt = (self if target_net is None else target_net).q_values(
            self._check_obs(batch.next_obs, "batch.next_obs"))
        return td_targets_from_q(batch.rewards, batch.terminals, qt, gamma, terminal)

    def td_loss_and_grads(self, batch, gamma: float, terminal: str = "absorbing",
                          target_net: QNetwork | None = None
                          ) -> tuple[float, dict[str, np.ndarray]]:
        """Eq. 1 on one mini-batch: L = 1/(2B) sum_b (Q(s_b, a_b) - y_b)^2 and dL/dtheta.

        Parameters
        ----------
        batch : refdop.nn.batch.Batch with B >= 1 transitions
            obs, next_obs (B, C, H, W) float; actions (B,) int; rewards (B,); terminals (B,)
        gamma, terminal, target_net : as in `td_targets`

        Returns
        -------
        loss : float
        grads : dict like `params` (same names and shapes), fresh arrays
        """
        if len(batch.actions) == 0:
            raise RefdopError("td_loss_and_grads needs a batch of at least 1 transition, got 0")
        y = self.td_targets(batch, gamma, terminal, target_net)  # before: it uses _infer only
        return self.loss_and_grads(batch.obs, batch.actions, y)

    def loss_and_grads(self, obs: np.ndarray, actions: np.ndarray, y: np.ndarray
                       ) -> tuple[float, dict[str, np.ndarray]]:
        """Eq. 1 with its targets given: L = 1/(2B) sum_b (Q(s_b, a_b) - y_b)^2 and dL/dtheta.

        obs (B, C, H, W) float, actions (B,) int, y float64 (B,) -> (loss, grads like params).
        """
        obs = self._check_obs(obs, "batch.obs")
        q = self._train.forward(self._params, obs, train=True)
        loss, dq = l2_td_loss(q, np.asarray(actions), y)
        return loss, self._train.backward(self._params, dq)
