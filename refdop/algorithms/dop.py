"""DOP, Algorithm 1 of the paper, line by line.

    for i = 1 .. I:
        s_0 <- random state from Delta
        for t = 1 .. T:
    1)      s_t <- execute pi^{i-1}(s_{t-1})
    2)      D^i <- UCT_DOP(s_t, lambda_i, eps_A)
    3)      D^{0:i} <- D^i U D^{0:i-1}
            (Q_theta.UPDATE(D^{0:i}, alpha, gamma)   here when config.update == 'step')
        Q_theta.UPDATE(D^{0:i}, alpha, gamma)        here when config.update == 'iteration'
    4)  pi^i(s) <- argmax_a Q_theta(s, a)

`Algorithm1.collect` is lines 1-3, `update` the UPDATE and `end_iteration` line 4;
refdop.experiment.harness runs them, times them and evaluates the result. Our readings
(PAPER_NOTES.md, "Ambiguities"): pi^0 is uniform random; UPDATE runs once per
iteration, as the text's step 3 says (Alg. 1 puts it in the t loop; `update='step'`
does that); a trajectory that reaches a terminal state restarts from a fresh
s_0 ~ Delta; pi^{i-1} stays frozen during iteration i even when UPDATE runs every step.

The loop is composed of two parts, so that the baselines that share it are short
definitions in the registry (refdop.algorithms), not subclasses of DOP:

    the candidate rule of the search (step 2a)     what is learned (a Learner)
    DOP          'admissible' (Eq. 2)              DOPLearner: Q_theta, D^{0:i}
    Q-CP         'admissible'                      QCPLearner: a table, D^{0:i}
    vanilla-UCT  'all'                             TreeLearner: the search tree
    random-UCT   'one-random'                      TreeLearner
"""

from __future__ import annotations

import importlib

import numpy as np

from refdop import config as cfg
from refdop.agent.dataset import Dataset
from refdop.agent.planner import SearchPlanner
from refdop.agent.policy import CachedObserver, QPolicy, RandomPolicy
from refdop.algorithms.base import Algorithm, Rollout
from refdop.nn import Adam, QNetwork
from refdop.nn.train import q_update
from refdop.search import QRows, Search, SearchParams, Transitions


class DOPLearner:
    """Q_theta, its optimiser and D^{0:i}: DOP's Learner (refdop.algorithms.base)."""

    def __init__(self, sim, config: cfg.Config, params, streams, search):
        self.sim, self.config, self.streams = sim, config, streams
        self.net = QNetwork(obs_shape=sim.obs_shape, n_actions=sim.n_actions,
                            conv_filters=config.conv_filters, hidden=config.hidden,
                            rng=streams.net_init)
        self.opt = Adam(self.net.params, lr=config.lr, beta1=config.beta1, beta2=config.beta2,
                        eps=config.adam_eps, grad_clip=config.grad_clip)
        self.data = Dataset(sim.obs_shape, sim.state_shape, sim.state_dtype)
        self.live = QPolicy(self.net, sim)  # Q_theta as it is trained
        self.loss: float | None = None
        self.updates = 0  # Adam steps so far
        self.previous = (RandomPolicy(sim.n_actions) if config.pi0 == "random"
                         else QPolicy(self.net.copy(), sim))  # pi^0

    def q_fn(self, states):
        """Q_theta for the search. With one UPDATE per iteration, pi^{i-1}'s frozen copy
        has the very same weights, so its cached rows serve both."""
        if self.config.update == "iteration" and isinstance(self.previous, QPolicy):
            return self.previous.q(states)
        return self.live.q(states)

    def rollout(self) -> Rollout:
        """pi^{i-1} for the roll-outs. With one UPDATE per iteration Q_theta and pi^{i-1}
        have the same weights: the roll-out reads the search's own Q rows (q_fn)."""
        if not isinstance(self.previous, QPolicy):
            return Rollout("random")
        return Rollout("q", self.q_fn if self.config.update == "iteration" else self.previous.q)

    def aggregate(self, batch: Transitions) -> None:
        """Alg. 1 line 3: D^{0:i} <- D^i U D^{0:i-1}."""
        obs = self.sim.observe_batch_u8
        self.data.add_batch(batch.states, obs(batch.states), batch.actions, batch.rewards,
                            batch.next_states, obs(batch.next_states), batch.terminals)

    def update(self, i: int, tick=None) -> None:
        """Q_theta.UPDATE(D^{0:i}, alpha, gamma): mini-batch passes of Eq. 1 with Adam.

        Skipped while D^{0:i} is still empty (every search so far started at the goal).
        `tick()` runs after every Adam step.
        """
        if len(self.data) == 0:
            return
        c = self.config
        stats = q_update(self.net, self.opt, self.data, gamma=c.gamma, batch_size=c.batch_size,
                         passes=c.passes, rng=self.streams.minibatch, terminal=c.terminal,
                         iteration=i, tick=tick)
        self.loss = float(stats["loss"])
        self.updates += stats["steps"]
        self.live.forget()  # the weights moved: cached Q rows are stale

    def next_policy(self):
        """Alg. 1 line 4: pi^i(s) = argmax_a Q_theta(s, a), frozen for iteration i+1."""
        self.previous = QPolicy(self.net.copy(), self.sim)
        return self.previous

    def policy(self):
        return self.previous

    def planning(self):
        """(q_fn, Rollout) of pi^i for a planner: q_fn(states [K, S]) -> float64 [K, A]
        runs the network on every state it is given, since the planner's table (QRows)
        keeps each row once. Nothing is shared with the training's Q cache, whose
        batches decide the training's bits. Images are kept across iterations (they do
        not change when Q does), where the simulator's are worth keeping
        (sim.cache_images)."""
        if not isinstance(self.previous, QPolicy):
            return None, Rollout("random")
        if not hasattr(self, "_observer"):
            self._observer = CachedObserver(self.sim) if self.sim.cache_images else None
        q_fn = QPolicy(self.previous.net, self.sim, observe=self._observer).compute
        return q_fn, Rollout("q", q_fn)

    def counters(self) -> dict:
        return dict(dataset=len(self.data), loss=self.loss, updates=self.updates)

    def checkpoint(self):
        return self.net


def _load(target: str):
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)


class Algorithm1(Algorithm):
    """Algorithm 1 over a candidate rule and a Learner (module docstring): UCT_DOP searches
    from the states pi^{i-1} visits, and the learner fed everything they executed."""

    def __init__(self, sim, config, params, streams, keys, rule: str, learner):
        super().__init__(sim, config, params, streams, keys)
        self.rule = rule
        self.search = Search(sim, rule, SearchParams.from_config(config), keys.key_fn,
                             keys.lookup_fn)
        learner_cls = _load(learner) if isinstance(learner, str) else learner
        self.learner = learner_cls(sim, config, params, streams, self.search)
        self.dataset = getattr(self.learner, "data", None)
        self.lam = cfg.lambda_schedule(config, 1)

    def _rows(self):
        """The Q rows the search reads during this iteration: Q for Eq. 2 (q), and the
        roll-out policy with its rows (qr, shared when it is the same function)."""
        learner, A = self.learner, self.sim.n_actions
        q = QRows(learner.q_fn, A, self.sim) if learner.q_fn is not None else None
        roll = learner.rollout() if self.config.rollout_policy == "greedy" else Rollout("random")
        if roll.kind != "q" or (q is not None and roll.q_fn == learner.q_fn):
            return q, roll.kind, None
        return q, roll.kind, QRows(roll.q_fn, A, self.sim)

    def collect(self, i, tick):
        """Lines 1-3 of iteration i; returns |D^i|."""
        sim, c, learner, rng = self.sim, self.config, self.learner, self.streams.search
        self.lam = lam = cfg.lambda_schedule(c, i)
        q, rollout, qr = self._rows()
        self.search.start_iteration()
        n_new = 0
        s = sim.reset(self.streams.sim)                                # s_0 ~ Delta
        for _t in range(1, c.T + 1):
            if sim.is_terminal(s):  # the goal was reached: start again from Delta
                s = sim.reset(self.streams.sim)
            a = int(learner.policy().act(s[None], rng)[0])
            s, _, _ = sim.step(s, a, self.streams.sim)                 # 1) s_t
            result = self.search.run(s, lam, rng, q=q, rollout=rollout, qr=qr)  # 2) D^i
            batch = result.executed
            if c.dataset_rollouts:
                batch = Transitions.concat([batch, result.rollouts], sim.state_shape,
                                           sim.state_dtype)
            learner.aggregate(batch)                                   # 3) D^{0:i}
            n_new += len(batch)
            if c.update == "step":
                learner.update(i, tick)                                # Q_theta.UPDATE
                q, rollout, qr = self._rows()  # Q_theta moved: its rows are stale
            tick()
        return n_new

    def update(self, i):
        if self.config.update == "iteration":
            self.learner.update(i, self.tick)                          # Q_theta.UPDATE

    def end_iteration(self, i):
        self.learner.next_policy()                                     # 4) pi^i

    def policy(self):
        return self.learner.policy()

    def counters(self):
        s = self.search
        return dict(states_explored=s.explored.total, states_new=s.explored.new_this_iteration,
                    states_generated=s.generated.total,
                    states_generated_new=s.generated.new_this_iteration,
                    nodes_expanded=s.nodes_expanded, sim_calls=s.sim_calls,
                    candidates_mean=s.candidates_mean(), lam=self.lam,
                    **self.learner.counters())

    def planner(self, i, descents=None):
        """UCT_DOP from every decision state with the learner's Q of iteration i and
        lambda_i, a fresh tree and `descents` (config.eval_descents) descents
        (refdop.agent.planner)."""
        c = self.config
        q_fn, roll = self.learner.planning()
        if c.rollout_policy == "random":
            roll = Rollout("random")
        params = SearchParams.from_config(c, descents=descents or c.eval_descents)
        return SearchPlanner(self.sim, self.rule, params, q_fn, self.lam, roll.kind,
                             self.search.tree if roll.kind == "tree" else None, c.eval_root)

    def checkpoint(self):
        return self.learner.checkpoint()

    def q_values(self, states):
        q_fn, _ = self.learner.planning()
        return None if q_fn is None else np.asarray(q_fn(states), np.float64)

    def visited_states(self):
        """The states of the tree: every state the searches explored."""
        tree = self.search.tree
        return tree.node_state[: tree.n_nodes].copy()
