"""The learning half from docs/spec/network.md: Q-network, Eq. 1's gradients, Adam, UPDATE.

Written from the documents alone, like oracle_from_spec.py (whose docstring says how to
run it). Plain NumPy, float64 throughout (the float32 `nav32` cases are computed in
float64 from the float32 weights and images, which their tolerances admit: docs/oracle.md,
"Precision").
"""
import numpy as np

PARAMS = ("conv.w", "conv.b", "fc1.w", "fc1.b", "fc2.w", "fc2.b")


def image_from_u8(obs_u8):
    """float32(u8) / float32(255), one float32 division, then widened to float64."""
    return (obs_u8.astype(np.float32) / np.float32(255.0)).astype(np.float64)


def im2col(x, stride):
    """Patches of the zero-padded input: [B, C*9, Ho, Wo], (c, u, v) in C order."""
    B, C, H, W = x.shape
    Ho, Wo = (H - 1) // stride + 1, (W - 1) // stride + 1
    xp = np.zeros((B, C, H + 2, W + 2))
    xp[:, :, 1:-1, 1:-1] = x
    cols = np.empty((B, C, 3, 3, Ho, Wo))
    for u in range(3):
        for v in range(3):
            cols[:, :, u, v] = xp[:, :, u:u + stride * (Ho - 1) + 1:stride,
                                  v:v + stride * (Wo - 1) + 1:stride]
    return cols.reshape(B, C * 9, Ho, Wo), xp.shape


def forward(p, x, stride):
    """Returns q and every intermediate the backward pass needs."""
    B = x.shape[0]
    F = p["conv.w"].shape[0]
    cols, _ = im2col(x, stride)
    conv = np.einsum("fk,bkij->bfij", p["conv.w"].reshape(F, -1), cols) \
        + p["conv.b"][None, :, None, None]
    Ho, Wo = conv.shape[2:]
    Hp, Wp = Ho // 2, Wo // 2
    windows = conv[:, :, :2 * Hp, :2 * Wp].reshape(B, F, Hp, 2, Wp, 2)
    # window order (0,0), (0,1), (1,0), (1,1)
    windows = windows.transpose(0, 1, 2, 4, 3, 5).reshape(B, F, Hp, Wp, 4)
    first_max = np.argmax(windows, axis=-1)  # argmax returns the first maximum
    pool = np.take_along_axis(windows, first_max[..., None], axis=-1)[..., 0]
    feat = pool.reshape(B, -1)  # (f, i, j) order
    z = feat @ p["fc1.w"].T + p["fc1.b"]
    hidden = np.maximum(z, 0.0)
    q = hidden @ p["fc2.w"].T + p["fc2.b"]
    cache = dict(x=x, cols=cols, conv=conv, first_max=first_max, pool=pool, feat=feat, z=z,
                 hidden=hidden, stride=stride)
    return q, cache


def loss_and_grads(p, x, stride, actions, y):
    q, c = forward(p, x, stride)
    B = len(y)
    diff = q[np.arange(B), actions].astype(np.float64) - y
    loss = np.sum(diff ** 2) / (2 * B)
    dq = np.zeros_like(q)
    dq[np.arange(B), actions] = diff / B
    g = {"fc2.w": dq.T @ c["hidden"], "fc2.b": dq.sum(0)}
    dz = (dq @ p["fc2.w"]) * (c["z"] > 0)  # ReLU'(0) = 0
    g["fc1.w"] = dz.T @ c["feat"]
    g["fc1.b"] = dz.sum(0)
    dpool = (dz @ p["fc1.w"]).reshape(c["pool"].shape)
    Bn, F, Hp, Wp = dpool.shape
    dwin = np.zeros((Bn, F, Hp, Wp, 4))
    np.put_along_axis(dwin, c["first_max"][..., None], dpool[..., None], axis=-1)
    dconv = np.zeros_like(c["conv"])
    dconv[:, :, :2 * Hp, :2 * Wp] = dwin.reshape(Bn, F, Hp, Wp, 2, 2) \
        .transpose(0, 1, 2, 4, 3, 5).reshape(Bn, F, 2 * Hp, 2 * Wp)
    g["conv.w"] = np.einsum("bfij,bkij->fk", dconv, c["cols"]).reshape(p["conv.w"].shape)
    g["conv.b"] = dconv.sum(axis=(0, 2, 3))
    return loss, g, q


def td_targets(rewards, terminals, next_q, gamma, rule):
    boot = rewards + gamma * next_q.max(axis=1)
    term = rewards / (1.0 - gamma) if rule == "absorbing" else rewards
    return np.where(terminals, term, boot)


class Adam:
    """Kingma & Ba's Algorithm 1 (textbook order), global-norm clipping when clip > 0."""

    def __init__(self, names, lr, beta1, beta2, eps, clip):
        self.names, self.lr, self.b1, self.b2 = names, lr, beta1, beta2
        self.eps, self.clip = eps, clip
        self.m, self.v, self.t = {}, {}, 0

    def step(self, theta, grads):
        self.t += 1
        g = {k: np.asarray(grads[k], np.float64) for k in self.names}
        if self.clip > 0:
            n = np.sqrt(sum(np.sum(g[k] ** 2) for k in self.names))
            if n > self.clip:
                g = {k: g[k] * (self.clip / n) for k in self.names}
        out = {}
        for k in self.names:
            self.m[k] = self.b1 * self.m.get(k, 0.0) + (1 - self.b1) * g[k]
            self.v[k] = self.b2 * self.v.get(k, 0.0) + (1 - self.b2) * g[k] ** 2
            m_hat = self.m[k] / (1 - self.b1 ** self.t)
            v_hat = self.v[k] / (1 - self.b2 ** self.t)
            out[k] = theta[k] - self.lr * m_hat / (np.sqrt(v_hat) + self.eps)
        return out


def network_input(x):
    if "obs_u8" in x:
        return image_from_u8(x["obs_u8"])
    return x["obs"].astype(np.float64)


def solve_qnet_forward(case, x):
    p = {k: x[k].astype(np.float64) for k in PARAMS}
    q, c = forward(p, network_input(x), case["params"]["conv_stride"])
    return {"q": q, "conv": c["conv"], "pool": c["pool"], "hidden": c["hidden"]}


def solve_qnet_grads(case, x):
    p = {k: x[k].astype(np.float64) for k in PARAMS}
    loss, g, _ = loss_and_grads(p, network_input(x), case["params"]["conv_stride"],
                                x["actions"], x["y"])
    return {"loss": np.float64(loss), **{f"grad.{k}": g[k] for k in PARAMS}}


def solve_adam(case, x):
    pr = case["params"]
    names = ("w", "b")
    opt = Adam(names, pr["lr"], pr["beta1"], pr["beta2"], pr["eps"], pr["grad_clip"])
    theta = {k: x[f"theta0.{k}"] for k in names}
    history = {k: [] for k in names}
    for t in range(pr["steps"]):
        theta = opt.step(theta, {k: x[f"grads.{k}"][t] for k in names})
        for k in names:
            history[k].append(theta[k])
    out = {f"theta.{k}": np.array(history[k]) for k in names}
    out.update({f"m.{k}": opt.m[k] for k in names})
    out.update({f"v.{k}": opt.v[k] for k in names})
    return out


DATA_FIELDS = ("states", "obs_u8", "actions", "rewards", "next_states", "next_obs_u8", "terminals")


def solve_q_update(case, x):
    pr = case["params"]
    data = {f: np.concatenate([x[f"before.{f}"], x[f"new.{f}"]]) for f in DATA_FIELDS}
    theta = {k: x[f"theta0.{k}"].astype(np.float64) for k in PARAMS}
    opt = Adam(PARAMS, pr["lr"], pr["beta1"], pr["beta2"], pr["eps"], pr["grad_clip"])
    order, bs, stride = x["order"], pr["batch_size"], pr["conv_stride"]
    losses = []
    for start in range(0, len(order), bs):
        rows = order[start:start + bs]
        next_q, _ = forward(theta, image_from_u8(data["next_obs_u8"][rows]), stride)
        y = td_targets(data["rewards"][rows], data["terminals"][rows], next_q, pr["gamma"],
                       pr["terminal"])
        loss, g, _ = loss_and_grads(theta, image_from_u8(data["obs_u8"][rows]), stride,
                                    data["actions"][rows], y)
        losses.append(loss)
        theta = opt.step(theta, g)
    out = {f"dataset.{f}": data[f] for f in DATA_FIELDS}
    out["losses"] = np.array(losses)
    out.update({f"theta.{k}": theta[k] for k in PARAMS})
    return out


def solve(case, x):
    return {"qnet_forward": solve_qnet_forward, "qnet_grads": solve_qnet_grads,
            "adam": solve_adam, "q_update": solve_q_update}[case["kind"]](case, x)
