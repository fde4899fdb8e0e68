"""Render one DOP search on nav as a Graphviz tree, for teaching.

    python examples/search_tree_dot.py [--out tree.dot] [--descents 8] [--seed 0]
    dot -Tpng tree.dot -o tree.png        # if Graphviz is installed

It builds an untrained Q-network (or loads --checkpoint, e.g. runs/.../qnet-seed0.npz),
runs one UCT_DOP call from a seeded start state with a few descents, and writes the
tree: visit counts, Q, the UCB score of Eq. 3, and the actions Eq. 2 pruned (grey).
"""

from __future__ import annotations

import argparse

import numpy as np

from refdop import config as cfg
from refdop.agent.policy import QPolicy
from refdop.nn import QNetwork
from refdop.nn.checkpoint import load_checkpoint
from refdop.search import QRows, Search, SearchParams, to_dot
from sims.nav import Nav


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="tree.dot")
    p.add_argument("--descents", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lam", type=float, default=0.5, help="lambda of Eq. 2")
    p.add_argument("--checkpoint", default=None, help="a qnet-seed<S>.npz from a run")
    args = p.parse_args()
    sim, rng = Nav(), np.random.default_rng(args.seed)
    if args.checkpoint:
        net = load_checkpoint(args.checkpoint, expect_obs_shape=sim.obs_shape,
                              expect_n_actions=sim.n_actions)[0]
    else:
        net = QNetwork(obs_shape=sim.obs_shape, n_actions=sim.n_actions, rng=rng)
    c = cfg.with_overrides(cfg.preset("nav"), [f"descents={args.descents}"])
    search = Search(sim, "admissible", SearchParams.from_config(c))
    q = QPolicy(net, sim)
    s = sim.reset(rng)
    # Q_theta for Eq. 2 and 3, and the roll-outs epsilon-greedy in the same Q
    search.run(s, args.lam, rng, q=QRows(q.q, sim.n_actions, sim), rollout="q")
    root = search.tree.find(sim.key(s))
    with open(args.out, "w", encoding="utf-8") as fh:
        fh.write(to_dot(search.tree, root=root, depth=2, C=c.C, action_names=sim.action_names))
    print(f"wrote {args.out}: {search.tree.n_nodes} nodes, {search.nodes_expanded} expansions; "
          f"render it with: dot -Tpng {args.out} -o tree.png")


if __name__ == "__main__":
    main()
