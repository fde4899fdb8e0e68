"""A fixed, seeded search workload shared by the search tests and the JIT-parity check.

`python tests/searchcase.py OUT.npz` runs it and saves every tree array and every
transition, so a test can run it with and without NUMBA_DISABLE_JIT=1 and compare.
"""

import sys

import numpy as np

from refdop import algorithms
from refdop import config as cfg
from refdop.agent.policy import EpsilonGreedy, TreePolicy
from refdop.search import Search, SearchParams
from sims.nav import Nav


def fake_q(sim):
    """A deterministic stand-in for Q_theta: a fixed function of the state key."""
    def q(states):
        keys = sim.keys(states)
        a = np.arange(sim.n_actions)
        return ((keys[:, None] * 31 + a[None, :] * 17) % 97) / 97.0 * 3.0
    return q


def params_of(**overrides) -> SearchParams:
    """The search's view of the default Config with `overrides`."""
    return SearchParams.from_config(cfg.Config(**overrides))


def rule_of(algo: str) -> str:
    """The candidate rule of a registered search-based algorithm."""
    return algorithms.get(algo).rule


#: every registered algorithm that plans with the UCT_DOP search
SEARCH_ALGOS = [n for n in algorithms.names() if algorithms.get(n).rule]


def run_case(variant, seed=0, calls=6, params=None, noise=0.05):
    params = params_of() if params is None else params
    sim = Nav(noise=noise)
    rng = np.random.default_rng(seed)
    search = Search(sim, rule_of(variant), params, capacity=8)  # tiny: forces growth
    policy = EpsilonGreedy(TreePolicy(search), 0.1, sim.n_actions)
    results = []
    for _ in range(calls):
        s = sim.reset(rng)
        results.append(search.run(s, 0.5, rng, q_fn=fake_q(sim), rollout_policy=policy.act))
    return sim, search, results


def dump(path):
    out = {}
    for v in SEARCH_ALGOS:
        _, search, results = run_case(v)
        for k, arr in search.tree.arrays().items():
            out[f"{v}/{k}"] = arr
        for j, r in enumerate(results):
            for f in ("states", "actions", "rewards", "next_states", "terminals"):
                out[f"{v}/{j}/{f}"] = getattr(r.executed, f)
        out[f"{v}/counts"] = np.array([search.explored.total, search.nodes_expanded,
                                       search.sim_calls])
    np.savez(path, **out)


if __name__ == "__main__":
    dump(sys.argv[1])
