"""Oracle cases, stages `nn`, `td`, `adam`, `update`: the learning half of DOP (Sec. 3.1).

    nn.*       Q_theta's forward pass (and its intermediate maps) and Eq. 1's gradients,
               for fixed weights, images, actions and targets
    td.*       Eq. 1's targets from given rewards, terminal flags and Qt(s', .)
    adam.*     20 Adam steps on given gradients
    update.*   Alg. 1 line 3 (aggregation) and one pass of Q_theta.UPDATE with the
               mini-batch order given
    nn.grads.pool_ties, nn.grads.relu_zero, nn.forward.u8_input: one convention each

Tolerances (docs/oracle.md justifies each): float64 networks allow for another
summation order (a few ulps per dot product); float32 networks for float32 rounding
of dot products over up to 2,048 terms, so that a float64 implementation fed the same
float32 weights passes too.
"""

from __future__ import annotations

import numpy as np

import sims
from refdop.agent.dataset import Dataset, minibatch_indices
from refdop.nn import Adam, QNetwork
from refdop.nn import layers as L
from refdop.nn.images import to_float_obs
from refdop.nn.qnet import PAD, PARAM_NAMES, td_targets_from_q
from refdop.nn.train import train_steps
from refdop.oracle.suite import Case, close, exact

NET_TOL = {"float64": close(1e-10, 1e-9), "float32": close(2e-5, 2e-4)}
GRAD_TOL = {"float64": close(1e-10, 1e-8), "float32": close(2e-5, 2e-3)}
TD_TOL = close(1e-12, 1e-12)
ADAM_TOL = {"theta": close(1e-12, 1e-12), "m": close(0.0, 1e-12), "v": close(0.0, 1e-12)}
UPDATE_TOL = {"theta": close(1e-9, 1e-7), "losses": close(1e-10, 1e-8)}
DATASET_FIELDS = ("states", "obs_u8", "actions", "rewards", "next_states", "next_obs_u8",
                  "terminals")


# --- compute (refdop's outputs from a case's inputs) -------------------------------------------
def _net(inputs: dict, p: dict, prefix: str = "") -> QNetwork:
    return QNetwork.from_params({k: inputs[prefix + k] for k in PARAM_NAMES},
                                obs_shape=tuple(p["obs_shape"]), n_actions=p["n_actions"],
                                conv_filters=p["conv_filters"], hidden=p["hidden"],
                                conv_stride=p["conv_stride"], dtype=np.dtype(p["dtype"]))


def _obs(inputs: dict, dtype) -> np.ndarray:
    """The network's input: `obs` in its dtype, or `obs_u8` as float32(u8) / float32(255)
    widened to the network's dtype (the pipeline's own conversion, Dataset.batch)."""
    if "obs_u8" in inputs:
        return to_float_obs(inputs["obs_u8"]).astype(dtype)
    return inputs["obs"].astype(dtype)


def compute_forward(inputs: dict, p: dict) -> dict:
    """kind qnet_forward: Q(obs) and the maps before it (reference layers, same dtype)."""
    net = _net(inputs, p)
    x = _obs(inputs, net.dtype)
    conv, _ = L.conv2d_forward(x, inputs["conv.w"], inputs["conv.b"], p["conv_stride"], PAD)
    pool, _ = L.maxpool2x2_forward(conv)
    hidden, _ = L.relu_forward(L.dense_forward(pool.reshape(len(x), -1), inputs["fc1.w"],
                                               inputs["fc1.b"])[0])
    return {"q": net.q_values(x), "conv": conv, "pool": pool, "hidden": hidden}


def compute_grads(inputs: dict, p: dict) -> dict:
    """kind qnet_grads: Eq. 1's loss and every parameter gradient, targets y given."""
    net = _net(inputs, p)
    loss, grads = net.loss_and_grads(inputs["obs"], inputs["actions"], inputs["y"])
    return {"loss": np.float64(loss), **{f"grad.{k}": g for k, g in grads.items()}}


def compute_td(inputs: dict, p: dict) -> dict:
    """kind td_targets: y_b of Eq. 1 from r, terminal and Qt(s', .)."""
    return {"y": td_targets_from_q(inputs["rewards"], inputs["terminals"], inputs["next_q"],
                                   p["gamma"], p["terminal"])}


def _adam(params: dict, p: dict) -> Adam:
    return Adam(params, lr=p["lr"], beta1=p["beta1"], beta2=p["beta2"], eps=p["eps"],
                grad_clip=p["grad_clip"])


def compute_adam(inputs: dict, p: dict) -> dict:
    """kind adam: theta after each of T steps on the given gradients, and m, v at the end."""
    names = [k[len("theta0."):] for k in inputs if k.startswith("theta0.")]
    theta = {k: inputs[f"theta0.{k}"].copy() for k in names}
    opt = _adam(theta, p)
    T = len(inputs[f"grads.{names[0]}"])
    traj = {k: np.empty((T, *theta[k].shape), theta[k].dtype) for k in names}
    for t in range(T):
        opt.step({k: inputs[f"grads.{k}"][t] for k in names})
        for k in names:
            traj[k][t] = theta[k]
    return {**{f"theta.{k}": traj[k] for k in names}, **{f"m.{k}": opt.m[k] for k in names},
            **{f"v.{k}": opt.v[k] for k in names}}


def compute_update(inputs: dict, p: dict) -> dict:
    """kind q_update: aggregate the new transitions, then one Adam step per mini-batch."""
    ds = Dataset(tuple(p["obs_shape"]), (inputs["before.states"].shape[1],), np.int64)
    for part in ("before", "new"):
        ds.add_batch(*(inputs[f"{part}.{f}"] for f in DATASET_FIELDS))
    net = _net(inputs, p, "theta0.")
    opt = _adam(net.params, p)
    batches = [ds.batch(idx) for idx in minibatch_indices(inputs["order"], p["batch_size"])]
    losses = train_steps(net, opt, batches, gamma=p["gamma"], terminal=p["terminal"],
                         iteration=1)
    return {**{f"dataset.{f}": np.array(getattr(ds, f)) for f in DATASET_FIELDS},
            "losses": np.array(losses), **{f"theta.{k}": v for k, v in net.params.items()}}


KINDS = {"qnet_forward": compute_forward, "qnet_grads": compute_grads,
         "td_targets": compute_td, "adam": compute_adam, "q_update": compute_update}


# --- build ------------------------------------------------------------------------------------
ARCHS = {  # name: obs_shape, n_actions, conv_filters, hidden, conv_stride, dtype, batch
    "small64": ((2, 6, 6), 4, 3, 5, 1, "float64", 3),
    "stride2_odd64": ((1, 9, 9), 3, 2, 4, 2, "float64", 2),
    "nav32": ((3, 32, 32), 125, 8, 8, 1, "float32", 2),
}


def _arch_params(name: str) -> dict:
    obs_shape, A, F, hidden, stride, dtype, _ = ARCHS[name]
    return {"arch": name, "obs_shape": list(obs_shape), "n_actions": A, "conv_filters": F,
            "hidden": hidden, "conv_stride": stride, "dtype": dtype}


def _weights_and_obs(name: str, rng: np.random.Generator) -> dict:
    """He-initialised weights (random biases for the small nets) and images."""
    obs_shape, A, F, hidden, stride, dtype, B = ARCHS[name]
    net = QNetwork(obs_shape=obs_shape, n_actions=A, conv_filters=F, hidden=hidden,
                   conv_stride=stride, dtype=np.dtype(dtype), rng=rng)
    params = {k: v.copy() for k, v in net.params.items()}
    if name == "nav32":  # real observations, biases 0 as initialised
        sim = sims.make("nav", obs_size=32)
        obs = to_float_obs(sim.observe_batch_u8(np.array([sim.reset(rng) for _ in range(B)])))
    else:
        for k in ("conv.b", "fc1.b", "fc2.b"):
            params[k] = (0.1 * rng.standard_normal(params[k].shape)).astype(dtype)
        obs = rng.random((B, *obs_shape)).astype(dtype)
    return {**params, "obs": obs}


def nn_cases(rng: np.random.Generator) -> list[Case]:
    out = []
    for name, (_, A, _, _, _, dtype, B) in ARCHS.items():
        p, w = _arch_params(name), _weights_and_obs(name, rng)
        tol = NET_TOL[dtype]
        maps = ("q", "conv", "pool", "hidden")
        out.append(Case(f"nn.forward.{name}", "qnet_forward", "Q(obs): conv 3x3 pad 1 -> "
                        "max-pool 2x2 -> dense ReLU -> dense; conv, pool, hidden optional",
                        p, w, tolerances=dict.fromkeys(maps, tol),
                        optional=("conv", "pool", "hidden"), platform=maps))
        g = {**w, "actions": rng.integers(0, A, B), "y": rng.normal(0.5, 1.0, B)}
        out.append(_grads_case(f"nn.grads.{name}", "Eq. 1: L = 1/(2B) sum (Q(s,a) - y)^2 and "
                               "dL/dtheta for every parameter", p, g, dtype))
    return out


def _grads_case(name: str, doc: str, p: dict, inputs: dict, dtype: str,
                bitwise: bool = False) -> Case:
    fields = ("loss", *(f"grad.{k}" for k in PARAM_NAMES))
    tol = {f: NET_TOL[dtype] if f == "loss" else GRAD_TOL[dtype] for f in fields}
    return Case(name, "qnet_grads", doc, p, inputs, tolerances=tol,
                platform=() if bitwise else fields)


def _dyadic(rng, shape, lo: int, hi: int, denom: int) -> np.ndarray:
    """Integers in [lo, hi] / denom (a power of two): exact floats, whose sums and
    products stay exact, so every summation order gives the same bits."""
    return rng.integers(lo, hi + 1, shape) / denom


def _small(arch: str, F: int, hidden: int, A: int) -> dict:
    return {"arch": arch, "obs_shape": [1, 6, 6], "n_actions": A, "conv_filters": F,
            "hidden": hidden, "conv_stride": 1, "dtype": "float64"}


def convention_cases(rng: np.random.Generator) -> list[Case]:
    """Cases that fail when a convention of docs/spec/network.md is violated: max-pool ties
    (the first maximum), ReLU's derivative at 0 (0), the u8 input's float32 division. The
    first two are dyadic (exact in any order: bitwise everywhere)."""
    B = 4
    ties = {"conv.w": np.ones((1, 1, 3, 3)), "conv.b": np.array([0.25]),
            "fc1.w": _dyadic(rng, (3, 9), -4, 4, 8),
            "fc1.b": (2 * rng.integers(-4, 5, 3) + 1) / 64,  # odd /64: never a 0 pre-activation
            "fc2.w": (2 * rng.integers(-2, 2, (2, 3)) + 1) / 8, "fc2.b": _dyadic(rng, 2, -4, 4, 8),
            "obs": _dyadic(rng, (B, 1, 6, 6), 0, 2, 4),  # 3x3 sums of {0, 1/4, 1/2}: many ties
            "actions": rng.integers(0, 2, B), "y": _dyadic(rng, B, -8, 8, 4)}
    feat = np.stack([rng.permutation(36).reshape(6, 6) / 64 for _ in range(B)])[:, None]
    w1 = _dyadic(rng, (4, 9), -4, 4, 8)
    pooled = feat.reshape(B, 3, 2, 3, 2).max(axis=(2, 4)).reshape(B, 9)
    b1 = (2 * rng.integers(-4, 5, 4) + 1) / 1024  # never 0 ...
    b1[:2] = -(w1[:2] * pooled[:2]).sum(1)  # ... except unit k on sample k: exactly 0
    centre = np.zeros((1, 1, 3, 3))
    centre[0, 0, 1, 1] = 1.0  # conv = identity: the pooled map is the input's 2x2 maxima
    relu = {"conv.w": centre, "conv.b": np.zeros(1), "fc1.w": w1, "fc1.b": b1,
            "fc2.w": (2 * rng.integers(-2, 2, (2, 4)) + 1) / 8, "fc2.b": _dyadic(rng, 2, -4, 4, 8),
            "obs": feat, "actions": rng.integers(0, 2, B), "y": _dyadic(rng, B, -8, 8, 4)}
    net = QNetwork(obs_shape=(3, 8, 8), n_actions=5, conv_filters=2, hidden=6,
                   dtype=np.float64, rng=rng)
    u8 = {**net.params, "conv.b": 0.1 * rng.standard_normal(2),
          "fc1.b": 0.1 * rng.standard_normal(6), "fc2.b": 0.1 * rng.standard_normal(5),
          "obs_u8": rng.integers(0, 256, (3, 3, 8, 8)).astype(np.uint8)}
    p_u8 = {"arch": "u8_input", "obs_shape": [3, 8, 8], "n_actions": 5, "conv_filters": 2,
            "hidden": 6, "conv_stride": 1, "dtype": "float64"}
    tol = NET_TOL["float64"]
    return [
        _grads_case("nn.grads.pool_ties", "max-pool ties (equal 3x3 sums of different "
                    "patches): the gradient goes to the first maximum in row-major window "
                    "order; no pre-activation is 0", _small("pool_ties", 1, 3, 2), ties,
                    "float64", True),
        _grads_case("nn.grads.relu_zero", "pre-activations exactly 0 (unit k on sample k): "
                    "ReLU'(0) = 0; no max-pool ties", _small("relu_zero", 1, 4, 2), relu,
                    "float64", True),
        Case("nn.forward.u8_input", "qnet_forward", "input obs_u8: x = float32(u8) / "
             "float32(255), then widened to float64 (not u8 / 255 in float64)", p_u8, u8,
             tolerances=dict.fromkeys(("q", "conv", "pool", "hidden"), tol),
             optional=("conv", "pool", "hidden"), platform=("q", "conv", "pool", "hidden")),
    ]


def td_cases(rng: np.random.Generator) -> list[Case]:
    B, A = 8, 5
    next_q = rng.normal(0.0, 1.0, (B, A))
    next_q[1] = -2.0  # all equal and negative
    next_q[2, 3] = next_q[2, 1] = next_q[2].max() + 1.0  # a tie at the max
    inputs = {"rewards": rng.random(B), "terminals": np.array([0, 1, 0, 1, 0, 0, 1, 0], bool),
              "next_q": next_q}
    doc = {"absorbing": "y = r + gamma max Qt(s', .), or r / (1 - gamma) at a terminal s'",
           "mask": "y = r + gamma max Qt(s', .), or r at a terminal s'"}
    cases = [Case(f"td.{m}", "td_targets", doc[m], {"gamma": 0.8, "terminal": m}, inputs,
                  tolerances={"y": TD_TOL}) for m in ("absorbing", "mask")]
    cases.append(Case("td.gamma_zero", "td_targets", "gamma = 0: y = r everywhere",
                      {"gamma": 0.0, "terminal": "absorbing"}, inputs, tolerances={"y": TD_TOL}))
    return cases


def _adam_case(name: str, doc: str, p: dict, grads: dict, theta0: dict) -> Case:
    inputs = {**{f"theta0.{k}": v for k, v in theta0.items()},
              **{f"grads.{k}": v for k, v in grads.items()}}
    tol = {f"{q}.{k}": ADAM_TOL[q] for q in ("theta", "m", "v") for k in theta0}
    # beta^t is libm's pow, and the clip's norm a BLAS dot: not the same bits everywhere
    return Case(f"adam.{name}", "adam", doc, {"steps": len(next(iter(grads.values()))), **p},
                inputs, tolerances=tol, platform=tuple(tol))


def adam_cases(rng: np.random.Generator, T: int = 20) -> list[Case]:
    base = {"lr": 1e-3, "beta1": 0.9, "beta2": 0.999, "eps": 1e-8, "grad_clip": 0.0}
    theta0 = {"w": rng.normal(0, 1, (3, 4)), "b": rng.normal(0, 1, 4)}
    scale = np.ldexp(1.0, rng.integers(-6, 7, T))[:, None]  # 2^k: exact, machine-independent
    grads = {"w": rng.normal(0, 1, (T, 3, 4)) * scale[..., None], "b": rng.normal(0, 1, (T, 4))}
    grads["b"][:, 0] = 0.0  # a parameter that never gets a gradient stays put
    tiny = {k: v * 1e-9 for k, v in grads.items()}
    return [
        _adam_case("plain", "Kingma & Ba Alg. 1 with bias correction, gradients of varied "
                   "scale", base, grads, theta0),
        _adam_case("tiny_grads", "gradients ~1e-9, where eps = 1e-8 (outside the square "
                   "root) matters", base, tiny, theta0),
        _adam_case("betas", "beta1 = 0.5, beta2 = 0.75, lr = 0.1: the bias correction at "
                   "work", {**base, "lr": 0.1, "beta1": 0.5, "beta2": 0.75}, grads, theta0),
        _adam_case("clip", "global-norm clipping at c = 1: n = sqrt(sum of g^2 over both "
                   "arrays); if n > c, g <- g * (c / n)",
                   {**base, "grad_clip": 1.0}, grads, theta0),
    ]


def _transitions(sim, rng, n: int, terminal_from=None) -> dict:
    """n nav transitions from reset states (noise off), the last one terminal if asked."""
    s = np.array([sim.reset(rng) for _ in range(n)])
    a = rng.integers(0, sim.n_actions, n)
    if terminal_from is not None:
        s[-1], a[-1] = terminal_from
    nxt, r, t = sim.step_batch_uniforms(s, a, np.tile([0.99, 0.0], (n, 1)))
    return {"states": s, "obs_u8": sim.observe_batch_u8(s), "actions": a, "rewards": r,
            "next_states": nxt, "next_obs_u8": sim.observe_batch_u8(nxt), "terminals": t}


def update_cases(rng: np.random.Generator) -> list[Case]:
    sim = sims.make("nav", obs_size=16)  # (at 8 pixels nav draws no robots)
    before = _transitions(sim, rng, 7)
    new = _transitions(sim, rng, 6, ([14, 12, 3, 15, 12, 3], 3))
    p = {"obs_shape": [3, 16, 16], "n_actions": 125, "conv_filters": 2, "hidden": 8,
         "conv_stride": 1, "dtype": "float64", "gamma": 0.8, "batch_size": 5, "lr": 1e-3,
         "beta1": 0.9, "beta2": 0.999, "eps": 1e-8, "grad_clip": 0.0}
    net = QNetwork(obs_shape=(3, 16, 16), n_actions=125, conv_filters=2, hidden=8,
                   dtype=np.float64, rng=rng)
    inputs = {**{f"before.{f}": v for f, v in before.items()},
              **{f"new.{f}": v for f, v in new.items()},
              **{f"theta0.{k}": v.copy() for k, v in net.params.items()},
              "order": rng.permutation(13)}
    tol = {**{f"dataset.{f}": exact() for f in DATASET_FIELDS}, "losses": UPDATE_TOL["losses"],
           **{f"theta.{k}": UPDATE_TOL["theta"] for k in PARAM_NAMES}}
    doc = ("D <- D U D^i (rows appended in order), then one Adam step of Eq. 1 per mini-batch "
           "order[0:5], order[5:10], order[10:13], targets from the current weights")
    platform = ("losses", *(f"theta.{k}" for k in PARAM_NAMES))
    clip = ("as update.absorbing, with Adam's global-norm clipping at 1 over the six "
            "gradient arrays of each mini-batch (the first batch's norm is below 1, the "
            "others above)")
    return [Case(f"update.{m}", "q_update", doc, {**p, "terminal": m}, inputs, tolerances=tol,
                 platform=platform) for m in ("absorbing", "mask")] + [
        Case("update.clip", "q_update", clip, {**p, "terminal": "absorbing", "grad_clip": 1.0},
             inputs, tolerances=tol, platform=platform)]


def build(rng: np.random.Generator) -> list[Case]:
    return (nn_cases(rng) + td_cases(rng) + adam_cases(rng) + update_cases(rng)
            + convention_cases(rng))
