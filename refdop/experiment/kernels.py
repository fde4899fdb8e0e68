"""The two halves of a run's Numba kernels, each called once at the smallest size, so that
two processes can compile them side by side (refdop.warmup; the first items of a
parallel sweep, refdop.experiment.seeds).

    training_network(task)   the float32 network as DOP trains and reads it: conv, pool,
                             dense forward and backward, Adam, on task's shapes, with
                             the simulator's observation and keys
    reference_network()      the float64 network (gradient checks, the oracle)
    search(task)             the search kernel on task's simulator (every rule shares
                             it), with the simulator's batch step

A kernel is compiled once per type signature, whatever the sizes, and cached on disk
(`@njit(cache=True)`), so a later process, or the other half's, loads it. Neither half
touches the other's kernels. What they compute is thrown away, and they draw from
their own Generator, never a run's.
"""

from __future__ import annotations

import numpy as np

PARTS = ("network", "search")


def training_network(task: str = "nav") -> None:
    """Q_theta.UPDATE on a 4-transition Dataset, then the Q rows a search reads."""
    import sims
    from refdop.agent.dataset import Dataset
    from refdop.agent.policy import QPolicy
    from refdop.nn import Adam, QNetwork
    from refdop.nn.train import q_update

    sim, rng = sims.make(task), np.random.default_rng(0)
    net = QNetwork(obs_shape=sim.obs_shape, n_actions=sim.n_actions, rng=rng)
    data = Dataset(sim.obs_shape, sim.state_shape, sim.state_dtype)
    # the next states are fresh start states, not steps: the simulator's batch step is
    # the search half's, which keeps the two halves' compile times even
    s, s2 = (np.stack([sim.reset(rng) for _ in range(4)]) for _ in range(2))
    a, r, t = np.zeros(4, np.int64), np.zeros(4), np.zeros(4, np.bool_)
    data.add_batch(s, sim.observe_batch_u8(s), a, r, s2, sim.observe_batch_u8(s2), t)
    q_update(net, Adam(net.params, lr=1e-3), data, gamma=0.8, batch_size=2, passes=1,
             rng=rng, iteration=1)
    QPolicy(net, sim).q(s)


def reference_network() -> None:
    """The float64 network's forward and backward: compiled once per dtype, whatever the
    shapes."""
    from refdop.nn.qnet import QNetwork

    rng = np.random.default_rng(0)
    net = QNetwork(obs_shape=(2, 9, 7), n_actions=5, hidden=8, dtype=np.float64, rng=rng)
    obs = rng.random((3, 2, 9, 7))
    net.q_values(obs)
    net.loss_and_grads(obs, np.array([0, 1, 4]), np.zeros(3))


def search(task: str = "nav") -> None:
    """One decision of Eq. 2's search, with a zero Q, from one start state, and one
    batch step of the simulator (the evaluation's)."""
    import sims
    from refdop import config as cfg
    from refdop.agent.planner import SearchPlanner
    from refdop.search import SearchParams

    sim, rng = sims.make(task), np.random.default_rng(0)
    params = SearchParams.from_config(cfg.preset(task), descents=1)
    planner = SearchPlanner(sim, "admissible", params,
                            lambda s: np.zeros((len(s), sim.n_actions)), 0.5, "q")
    s = np.stack([sim.reset(rng)])
    planner.act(s, rng)
    sim.step_batch(s, np.zeros(1, np.int64), rng)


def compile_part(part: str, task: str) -> None:
    """Call one half (PARTS) of `task`'s kernels."""
    {"network": training_network, "search": search}[part](task)
