"""DOP, Algorithm 1 of the paper, line by line; and the loop its baselines share.

    for i = 1 .. I:
        s_0 <- random state from Delta
        for t = 1 .. T:
    1)      s_t <- execute pi^{i-1}(s_{t-1})
    2)      D^i <- UCT_DOP(s_t, lambda_i, eps_A)
    3)      D^{0:i} <- D^i U D^{0:i-1}
            (Q_theta.UPDATE(D^{0:i}, alpha, gamma)   here when config.update == 'step')
        Q_theta.UPDATE(D^{0:i}, alpha, gamma)        here when config.update == 'iteration'
    4)  pi^i(s) <- argmax_a Q_theta(s, a)

Our readings (PAPER_NOTES.md, "Ambiguities"): pi^0 is uniform random; UPDATE runs
once per iteration, as the text's step 3 says (Alg. 1 puts it in the t loop;
`update='step'` does that); a trajectory that reaches a terminal state restarts
from a fresh s_0 ~ Delta; pi^{i-1} stays frozen during iteration i even when
UPDATE runs every step.

`run_dop(sim, config, seed)` is the public entry point; `run_algorithm` runs any of
'dop', 'vanilla-uct', 'random-uct' through the same loop, so all three share the
evaluation, the results format and the figures.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from refdop import config as cfg
from refdop.baselines import UCTLearner
from refdop.dataset import Dataset
from refdop.errors import RefdopError
from refdop.evaluate import evaluate
from refdop.nn import Adam, QNetwork
from refdop.nn.train import q_update
from refdop.policy import EpsilonGreedy, QPolicy, RandomPolicy
from refdop.search import ImageKeyer, Search, SearchParams, Transitions
from refdop.seeding import make_streams

ALGOS = ("dop", "vanilla-uct", "random-uct")


@dataclass
class IterationRecord:
    """What one iteration produced. `metrics` is deterministic; `timing` is wall time."""

    iteration: int
    metrics: dict[str, Any]
    timing: dict[str, float]


@dataclass
class History:
    """A finished (or running) run: its records, final policy and learned objects."""

    task: str
    algo: str
    seed: int
    config: cfg.Config
    records: list[IterationRecord] = field(default_factory=list)
    policy: Any = None
    net: QNetwork | None = None
    dataset: Dataset | None = None
    search: Search | None = None


class DOPLearner:
    """Q_theta, its optimiser and D^{0:i}: the learning half of Algorithm 1."""

    def __init__(self, sim, config: cfg.Config, streams):
        self.sim, self.config, self.streams = sim, config, streams
        self.net = QNetwork(obs_shape=sim.obs_shape, n_actions=sim.n_actions,
                            conv_filters=config.conv_filters, hidden=config.hidden,
                            rng=streams.net_init)
        self.opt = Adam(self.net.params, lr=config.lr, beta1=config.beta1, beta2=config.beta2,
                        eps=config.adam_eps, grad_clip=config.grad_clip)
        self.data = Dataset(sim.obs_shape, sim.state_shape, sim.state_dtype)
        self.live = QPolicy(self.net, sim)  # Q_theta as it is trained
        self.loss: float | None = None
        self.previous = (RandomPolicy(sim.n_actions) if config.pi0 == "random"
                         else QPolicy(self.net.copy(), sim))  # pi^0

    def q_fn(self, states):
        """Q_theta for the search. With one UPDATE per iteration, pi^{i-1}'s frozen copy
        has the very same weights, so its cached rows serve both."""
        if self.config.update == "iteration" and isinstance(self.previous, QPolicy):
            return self.previous.q(states)
        return self.live.q(states)

    def dataset_size(self) -> int:
        return len(self.data)

    def aggregate(self, batch) -> None:
        """Alg. 1 line 3: D^{0:i} <- D^i U D^{0:i-1}."""
        obs = self.sim.observe_batch_u8
        self.data.add_batch(batch.states, obs(batch.states), batch.actions, batch.rewards,
                            batch.next_states, obs(batch.next_states), batch.terminals)

    def update(self, i: int) -> None:
        """Q_theta.UPDATE(D^{0:i}, alpha, gamma): mini-batch passes of Eq. 1 with Adam.

        Skipped while D^{0:i} is still empty (every search so far started at the goal).
        """
        if len(self.data) == 0:
            return
        c = self.config
        stats = q_update(self.net, self.opt, self.data, gamma=c.gamma, batch_size=c.batch_size,
                         passes=c.passes, rng=self.streams.minibatch, terminal=c.terminal,
                         iteration=i)
        self.loss = float(stats["loss"])
        self.live.forget()  # the weights moved: cached Q rows are stale

    def next_policy(self):
        """Alg. 1 line 4: pi^i(s) = argmax_a Q_theta(s, a), frozen for iteration i+1."""
        self.previous = QPolicy(self.net.copy(), self.sim)
        return self.previous


def _key_fns(sim, config: cfg.Config):
    """(key_fn, lookup_fn) of config.key: the exact key, or Sec. 3.2's image comparison."""
    if config.key == "image":
        keyer = ImageKeyer(sim.observe_u8, config.xi)
        return keyer.keys, keyer.lookup
    return sim.keys, sim.keys


class _Stopwatch:
    """Wall time of an iteration, split into training, evaluation and the rest (search)."""

    def __init__(self):
        self.t0, self.parts = time.perf_counter(), {"train": 0.0, "eval": 0.0}

    @contextmanager
    def part(self, name: str):
        t = time.perf_counter()
        yield
        self.parts[name] += time.perf_counter() - t

    def timing(self) -> dict[str, float]:
        total = time.perf_counter() - self.t0
        return dict(search=total - sum(self.parts.values()), **self.parts, total=total)


def _metrics(ev: dict, floor: float, search: Search, learner, n_new: int, lam: float) -> dict:
    """The deterministic metrics of one iteration (results.jsonl's `metrics`)."""
    return dict(
        reward=ev["reward"], reward_std=ev["reward_std"], success=ev["success"],
        random_policy_reward=floor,
        states_explored=search.explored.total, states_new=search.explored.new_this_iteration,
        states_generated=search.generated.total,
        states_generated_new=search.generated.new_this_iteration,
        nodes_expanded=search.nodes_expanded, sim_calls=search.sim_calls,
        candidates_mean=search.candidates_mean(), transitions=n_new,
        dataset=learner.dataset_size(), loss=learner.loss, lam=lam,
        episode_rewards=ev["episode_rewards"])


def iterate_run(sim, config: cfg.Config, seed: int, algo: str = "dop",
                history: History | None = None) -> Iterator[IterationRecord]:
    """Run `algo` on `sim` for config.iterations iterations, yielding one record each.

    The loop is Algorithm 1; its line numbers are in the comments.
    """
    if algo not in ALGOS:
        raise RefdopError(f"algo must be one of {', '.join(ALGOS)}, got {algo!r}")
    if sim.noise != config.noise:
        raise RefdopError(f"the simulator's noise {sim.noise!r} differs from config.noise "
                          f"{config.noise!r}; build it with sims.make(task, noise=config.noise)")
    streams = make_streams(seed)
    key_fn, lookup_fn = _key_fns(sim, config)
    search = Search(sim, algo, SearchParams.from_config(config), key_fn, lookup_fn)
    learner = DOPLearner(sim, config, streams) if algo == "dop" else UCTLearner(search)
    if history is not None:  # live objects: they fill in as the run goes
        history.search = search
        history.net = getattr(learner, "net", None)
        history.dataset = getattr(learner, "data", None)
    rng = streams.search
    # The same evaluation episodes under a uniformly random policy: the floor to beat.
    floor = evaluate(sim, RandomPolicy(sim.n_actions), config.eval_episodes,
                     config.eval_horizon, streams.evaluation)["reward"]
    for i in range(1, config.iterations + 1):
        clock = _Stopwatch()
        lam = cfg.lambda_schedule(config, i)
        rollout = EpsilonGreedy(learner.previous, config.rollout_eps, sim.n_actions)
        search.start_iteration()
        n_new = 0
        s = sim.reset(streams.sim)                                     # s_0 ~ Delta
        for _t in range(1, config.T + 1):
            if sim.is_terminal(s):  # the goal was reached: start again from Delta
                s = sim.reset(streams.sim)
            a = int(learner.previous.act(s[None], rng)[0])
            s, _, _ = sim.step(s, a, streams.sim)                      # 1) s_t
            result = search.run(s, lam, rng, q_fn=learner.q_fn,        # 2) D^i
                                rollout_policy=rollout.act)
            batch = result.executed
            if config.dataset_rollouts:
                batch = Transitions.concat([batch, result.rollouts], sim.state_shape,
                                           sim.state_dtype)
            learner.aggregate(batch)                                   # 3) D^{0:i}
            n_new += len(batch)
            if config.update == "step":
                with clock.part("train"):
                    learner.update(i)                                  # Q_theta.UPDATE
        if config.update == "iteration":
            with clock.part("train"):
                learner.update(i)                                      # Q_theta.UPDATE
        policy = learner.next_policy()                                 # 4) pi^i
        with clock.part("eval"):
            ev = evaluate(sim, policy, config.eval_episodes, config.eval_horizon,
                          streams.evaluation)
        if history is not None:
            history.policy = policy
        yield IterationRecord(i, _metrics(ev, floor, search, learner, n_new, lam),
                              clock.timing())


def run_algorithm(sim, config: cfg.Config, seed: int, algo: str = "dop",
                  callback: Callable[[IterationRecord], None] | None = None) -> History:
    """Run `algo` to the end; `callback(record)` is called after every iteration."""
    history = History(task=sim.name, algo=algo, seed=seed, config=config)
    for rec in iterate_run(sim, config, seed, algo, history):
        history.records.append(rec)
        if callback is not None:
            callback(rec)
    return history


def run_dop(sim, config: cfg.Config, seed: int,
            callback: Callable[[IterationRecord], None] | None = None) -> History:
    """Algorithm 1 (DOP) on `sim` with `config` and run seed `seed`."""
    return run_algorithm(sim, config, seed, "dop", callback)
