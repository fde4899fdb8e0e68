"""The words of the walkthrough: each panel's paper sentence and the code that computes it.

One table, read by the page (html.py), its Markdown twin (markdown.py) and
docs/reading-guide.md's reader, so that the quotes and function names have one home.
Quotes are the paper's (dop_aamas18.tex, Sec. 3), with its symbols in Unicode.
"""

from __future__ import annotations

from typing import NamedTuple


class Panel(NamedTuple):
    id: str
    title: str
    where: str            # the paper's place
    quote: str            # its sentence or equation
    code: tuple[str, ...]  # module.function that computes what the panel shows


PANELS = (
    Panel("panel-state", "The state s_t",
          "Algorithm 1, line 1; Sec. 3.1",
          "Get state s_t by executing π^{i−1}(s_{t−1}). […] The input of the network is an "
          "image capturing the state of the environment, and its output is the Q value for "
          "each action.",
          ("refdop.algorithms.dop.Algorithm1.collect", "sims.base.Simulator.observe_u8",
           "sims.base.Simulator.render_rgb")),
    Panel("panel-q", "Q_θ(s_t, ·) over all actions, and the exact Q*",
          "Sec. 3.1, Eq. 1",
          "ℓ2(r_{t+1} + γ max_{a'} Q_θ(s_{t+1}, a'), Q_θ(s_t, a_t))  (1): the network is "
          "trained toward this target; Q* is its fixed point.",
          ("refdop.nn.qnet.QNetwork.q_values", "refdop.search.tables.QRows.fill",
           "refdop.exact.solve_q_star")),
    Panel("panel-eq2", "Eq. 2: the admissible actions",
          "Sec. 3.2, step 2(a), Eq. 2; Algorithm 1's data",
          "we only allow actions a such that Q_θ(s_{t+(h−1)}, a) >= λ max_a "
          "Q_θ(s_{t+(h−1)}, a) + ε_Ã  (2), where λ is typically initialized to 0.5 and "
          "increases with the number of iterations i. Through ε_Ã, a certain amount of "
          "exploration is guaranteed. [Algorithm 1: ε_Ã probability for random admissible "
          "actions.]",
          ("refdop.search.admissible.admissible_into", "refdop.search.kernel._candidates",
           "refdop.config.lambda_schedule")),
    Panel("panel-descents", "Descent by descent: Eq. 3, the roll-outs, the backup",
          "Sec. 3.2, steps 2(b) and 2(c), Eq. 3",
          "selects and executes the best action a*_h ∈ Ã according to e = C · sqrt(log(Σ_a "
          "η(s_{t+(h−1)}, a)) / η(s_{t+(h−1)}, a)), a*_h = argmax_a Q_θ(s_{t+(h−1)}, a) + e "
          "(3) […] runs M simulations (or roll-outs), by executing an ε-greedy policy based "
          "on π^{i−1} until a terminal state is reached.",
          ("refdop.search.tree.ucb_scores", "refdop.search.tree._argmax_ties",
           "refdop.search.kernel._rollouts", "refdop.search.tree.backup",
           "refdop.search.kernel.search (its Trace)")),
    Panel("panel-tree", "The tree after each step",
          "Sec. 3.2, Eq. 3",
          "η(s_{t+(h−1)}, a) is the number of occurrences of a in s_{t+(h−1)}.",
          ("refdop.search.tree.Tree", "refdop.search.tree.backup",
           "refdop.explain.replay.replay (the kernel rerun step by step, checked)")),
    Panel("panel-executed", "The executed transitions: D^i",
          "Sec. 3.2, step 2; Algorithm 1, lines 2-3",
          "DOP uses UCT as an expert and collects, a dataset D^i of H transitions experienced "
          "in simulation. […] D^{0:i} ← D^i ∪ D^{0:i−1}.",
          ("refdop.search.search.SearchResult.executed",
           "refdop.algorithms.dop.DOPLearner.aggregate",
           "refdop.agent.dataset.Dataset.add_batch")),
    Panel("panel-update", "UPDATE: Eq. 1 with Adam",
          "Sec. 3.1, Eq. 1; Algorithm 1, Q_θ.UPDATE(D^{0:i}, α, γ)",
          "the network is always re-trained using mini-batches of samples randomly selected "
          "within D^{0:i}, until the dataset is exhaustively used. […] The optimization is "
          "performed using an Adam optimizer with a learning rate α selected according to "
          "the task.",
          ("refdop.nn.train.q_update", "refdop.agent.dataset.Dataset.batches",
           "refdop.nn.qnet.QNetwork.td_targets", "refdop.nn.qnet.QNetwork.td_loss_and_grads",
           "refdop.nn.adam.Adam.step")),
)

BY_ID = {p.id: p for p in PANELS}
