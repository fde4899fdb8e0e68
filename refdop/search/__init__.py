"""UCT_DOP and its baselines (Sec. 3.2): one search, in Numba, and its Python driver.

    kernel.py      the search itself: candidates (Eq. 2), selection (Eq. 3), roll-outs,
                   backup, for every algorithm and every caller
    admissible.py  Eq. 2, the admissible set
    tree.py        the tree as structure-of-arrays, Eq. 3's scores, the backup
    search.py      Python's side: one training call (Search.run), planner decisions (plan)
    tables.py      Q rows by state key, filled when the kernel reports them missing
    explored.py    explored-state counts (the paper's x-axis), the image comparison
    dot.py         a tree as Graphviz
"""

from refdop.search.admissible import admissible_mask, admissible_set
from refdop.search.explored import ExploredStates, ImageKeyer
from refdop.search.search import (
    RULES,
    Search,
    SearchParams,
    SearchResult,
    Transitions,
    candidate_rule,
    plan,
)
from refdop.search.tables import QRows
from refdop.search.tree import ROOT, UNEXPANDED, Tree

__all__ = ["ROOT", "RULES", "UNEXPANDED", "ExploredStates", "ImageKeyer", "QRows", "Search",
           "SearchParams", "SearchResult", "Transitions", "Tree", "admissible_mask",
           "admissible_set", "candidate_rule", "plan"]

from refdop.search.dot import to_dot  # noqa: E402  (after the names it draws on)

__all__ += ["to_dot"]
