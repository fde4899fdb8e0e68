"""to_dot: DOT text of a search tree, with pruned actions greyed out, for teaching."""

import re

import numpy as np
from searchcase import fake_q, params_of, rule_of

from refdop.search import QRows, Search, to_dot
from sims.nav import Nav


def _search(variant):
    sim = Nav(noise=0.0)
    search = Search(sim, rule_of(variant), params_of(descents=3, eps_mode="offset"))
    rng = np.random.default_rng(0)
    s = sim.reset(rng)
    q = QRows(fake_q(sim), sim.n_actions, sim) if search.rule == "admissible" else None
    search.run(s, 0.5, rng, q=q, rollout="q" if q is not None else "tree")
    return sim, search, search.tree.find(sim.key(s))


def test_dop_tree_shows_counts_q_scores_and_pruned_actions():
    sim, search, root = _search("dop")
    dot = to_dot(search.tree, root=root, depth=2, action_names=sim.action_names)
    assert dot.startswith("digraph search {") and dot.rstrip().endswith("}")
    assert dot.count("{") == dot.count("}")
    edges = [ln for ln in dot.splitlines() if "->" in ln and "style=dashed" not in ln]
    assert edges and all(re.search(r"eta=\d+  Q=[-\d.e]+\\nscore=", ln) for ln in edges)
    pruned = int((~search.tree.candidate[root]).sum())
    assert pruned > 4  # Eq. 2 pruned most of the 125 actions at the root
    assert f"{pruned - 4} more pruned" in dot
    assert dot.count("color=grey70, style=dashed];") >= 4
    # every expanded candidate of the root is drawn, named by its action
    for a in np.flatnonzero(search.tree.candidate[root]):
        assert sim.action_names[a] in dot


def test_baseline_tree_has_no_pruned_actions():
    _, search, root = _search("random-uct")
    dot = to_dot(search.tree, root=root, depth=3)
    assert "pruned" not in dot and "->" in dot
