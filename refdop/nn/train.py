"""Q_theta.UPDATE(D^{0:i}, alpha, gamma) of Algorithm 1: Eq. 1 minimised with Adam (Sec. 3.1).

Sec. 3.1: "the network is always re-trained using mini-batches of samples randomly
selected within D^{0:i}, until the dataset is exhaustively used", minimising the L2
loss of Eq. 1 with Adam at learning rate alpha (the optimiser's lr).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np

from refdop.errors import NumericalError, RefdopError
from refdop.nn.adam import Adam
from refdop.nn.batch import Batch, TrainingSet
from refdop.nn.qnet import QNetwork


def advice(opt: Adam | None) -> str:
    """What to change when an update diverged: the config key really at fault.

    Adam's denominator sqrt(v_hat) + eps is 0 for a gradient entry that is 0 when eps
    rounds to 0 in the parameters' dtype (0/0 = nan): then adam_eps is at fault.
    Otherwise the step size is: every Adam step moves a parameter by about lr.
    """
    if opt is not None and opt.eps_underflows():
        return f"adam_eps={opt.eps:g} rounds to 0 in the network's dtype; raise adam_eps"
    return "try a smaller lr"


def check_finite(loss: float, grads: dict[str, np.ndarray], iteration: int, step: int,
                 opt: Adam | None = None) -> None:
    """Raise NumericalError (one line, naming iteration and step) on a nan/inf loss or gradient.

    sum(g^2) is nan when any entry is nan and inf when one is inf (or when the squares
    overflow, which is a divergence too), so one dot product per array is the check.
    Gradients that tile one buffer (KernelNet's) are first checked by one dot over it:
    when that is finite so is each array's (up to rounding at the dtype's largest value).
    """
    where = f"Q update diverged at iteration {iteration}, step {step}"
    if not math.isfinite(loss):
        raise NumericalError(f"{where}: loss is {loss} ({advice(opt)})")
    flat = getattr(grads, "flat", None)
    if flat is not None and math.isfinite(_sum_of_squares(flat)):
        return
    for name, g in grads.items():
        sq = _sum_of_squares(g)
        if not math.isfinite(sq):
            raise NumericalError(f"{where}: gradient of {name} has sum of squares {sq} "
                                 f"({advice(opt)})")


def check_params(params: dict[str, np.ndarray], iteration: int, step: int,
                 opt: Adam | None = None) -> None:
    """Raise NumericalError when a parameter is nan or inf after Adam step `step`."""
    for name, p in params.items():
        if not math.isfinite(_sum_of_squares(p)):
            raise NumericalError(f"Q update diverged at iteration {iteration}, step {step}: "
                                 f"parameter {name} is not finite after the Adam step "
                                 f"({advice(opt)})")


def _sum_of_squares(a: np.ndarray) -> float:
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow to inf is what we seek
        return float(np.dot(a.ravel(), a.ravel()))


def train_steps(net: QNetwork, opt: Adam, batches: Iterable[Batch], *, gamma: float,
                terminal: str = "absorbing", iteration: int,
                target_net: QNetwork | None = None,
                tick: Callable[[], None] | None = None) -> list[float]:
    """The body of `q_update` with its mini-batches as an input: for each batch in order,
    the loss L of Eq. 1 and one Adam step on dL/dtheta, then `tick()` if given. Returns
    the losses (before each step).

    Raises NumericalError, naming `iteration`, the step and the config key at fault
    (`advice`), on a nan/inf loss or gradient (the step is not taken), or on nan/inf
    parameters after the last step. NumPy's floating-point warnings are silenced inside:
    these checks report the outcome, in one line.
    """
    losses, step = [], 0
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        for step, batch in enumerate(batches, start=1):
            loss, grads = net.td_loss_and_grads(batch, gamma, terminal, target_net)
            check_finite(loss, grads, iteration, step, opt)
            opt.step(grads)
            losses.append(loss)
            if tick is not None:
                tick()
        if step:
            check_params(net.params, iteration, step, opt)
    return losses


def q_update(net: QNetwork, opt: Adam, dataset: TrainingSet, *, gamma: float, batch_size: int,
             passes: int, rng: np.random.Generator, terminal: str = "absorbing",
             iteration: int, target_net: QNetwork | None = None,
             tick: Callable[[], None] | None = None) -> dict:
    """Q_theta.UPDATE(D^{0:i}, alpha, gamma) (Algorithm 1; Sec. 3.1, Eq. 1).

    For each of `passes` passes, one seeded permutation of D^{0:i} cut into mini-batches
    (Dataset.batches); for each mini-batch, one Adam step on

        L = 1/(2B) sum_b (Q(s_b, a_b) - y_b)^2,   y_b = r_b + gamma max_a' Qt(s'_b, a')

    (terminal targets and Qt as in QNetwork.td_targets). With target_net=None the
    targets use the current network, re-evaluated at every step (DOP); the DQN
    baseline passes its frozen copy.

    Parameters
    ----------
    net : the network trained in place; `opt` must be Adam(net.params, ...).
    dataset : D^{0:i}, not empty.
    gamma, terminal, target_net : as in QNetwork.td_targets.
    batch_size, passes : mini-batch size and passes over D^{0:i} (>= 1).
    rng : Generator for the mini-batch order.
    iteration : i, named in the NumericalError message.
    tick : called after every Adam step, so that a long update shows progress.

    Returns
    -------
    {"loss": mean mini-batch loss (before each step), "last_loss": the last one,
     "steps": number of Adam steps, "transitions": len(dataset)}

    Raises
    ------
    NumericalError when a loss or a gradient is nan or inf (the step is not taken), or
    the parameters after the last step (train_steps).
    """
    if opt.params is not net.params:
        raise RefdopError("q_update: opt must be built on net.params (Adam(net.params, ...))")
    if len(dataset) == 0:
        raise RefdopError(f"q_update at iteration {iteration}: D^{{0:i}} is empty; "
                          "aggregate transitions first (Alg. 1 line 3)")
    losses = train_steps(net, opt, dataset.batches(batch_size, rng, passes), gamma=gamma,
                         terminal=terminal, iteration=iteration, target_net=target_net,
                         tick=tick)
    return {"loss": float(np.mean(losses)), "last_loss": losses[-1], "steps": len(losses),
            "transitions": len(dataset)}
