"""DQN, the deep Q-network baseline (Mnih et al. 2015, Nature 518, "Human-level control
through deep reinforcement learning"), Algorithm 1 "deep Q-learning with experience replay":

    initialise replay memory D to capacity N                       (dqn_replay)
    initialise Q with random weights theta; Q^ with theta^- = theta
    for each episode:
        s_1 ~ Delta                                                (sim.reset)
        for t = 1 .. T_ep:                                         (eval_horizon)
    1)      with probability eps_t a random action a_t, else argmax_a Q(s_t, a; theta)
    2)      execute a_t: observe r_t and s_{t+1}; store (s_t, a_t, r_t, s_{t+1}) in D
    3)      sample a random mini-batch (s_j, a_j, r_j, s_{j+1}) ~ U(D)
    4)      y_j = r_j + gamma max_a' Q^(s_{j+1}, a'; theta^-)  (terminal s_{j+1}: as DOP)
    5)      a gradient step on the loss of (y_j - Q(s_j, a_j; theta))
    6)      every C steps Q^ <- Q                                  (dqn_target_sync)

The network, its input images and its optimiser are DOP's (refdop.nn.QNetwork, Adam
on config.lr, beta1, beta2, adam_eps, grad_clip, batch_size), so that only the way
data is gathered and learned from differs. Steps 3-6 run once every `dqn_train_every`
transitions, once D holds at least batch_size transitions. Mnih et al.'s values
(Extended Data Table 1) and ours, scaled to runs of about 10^4 transitions:

    Mnih et al.                            refdop
    replay memory size N       10^6        dqn_replay        10,000
    target network update C    10^4        dqn_target_sync   100 Adam steps
    update frequency           4           dqn_train_every   4 transitions
    initial / final epsilon    1 / 0.1     dqn_eps_start/end 1 / 0.1
    final exploration frame    10^6        dqn_eps_decay     2,000 transitions
    replay start size          5 10^4      batch_size        32
    minibatch size             32          batch_size        32

Shapes: an image is uint8 (C, H, W) in D and float32 (B, C, H, W) in [0, 1] in a
mini-batch; Q(s, .) is (B, A); the targets y are float64 (B,).

Our readings:
- Loss (dqn_loss): 'l2', Eq. 1 of DOP, by default. Mnih et al. clip the TD error to
  [-1, 1] (the Huber loss, 'huber' here) because Atari scores have unbounded, game-
  dependent scales. Our rewards lie in [0, 1] and every target in [0, 1 / (1 - gamma)],
  so that reason does not carry over, and sharing Eq. 1 with DOP keeps the comparison
  about data collection and the target network, not about the loss.
- Terminal targets follow config.terminal, as DOP's (refdop.values).
- Episodes last at most eval_horizon steps (the evaluation's horizon) and restart from
  Delta at a terminal; every iteration starts a fresh episode, as DOP's s_0 ~ Delta.
- eps_t falls linearly from dqn_eps_start to dqn_eps_end over the first dqn_eps_decay
  transitions of the run (`epsilon`), then stays at dqn_eps_end.
- Budget: each iteration takes dqn_budget transitions; 0 (the default) matches a DOP
  iteration's simulator calls through `matched_budget`, a formula of the config alone.
- The Adam steps run inside `collect`, interleaved with the transitions as in Algorithm
  1, so the harness times them as part of the iteration's interaction, not its update.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from refdop.agent.planner import GreedyPlanner
from refdop.agent.policy import QPolicy
from refdop.algorithms.base import Algorithm
from refdop.algorithms.replay import ReplayBuffer
from refdop.config import Validated, param
from refdop.nn import Adam, QNetwork
from refdop.nn.images import to_float_obs
from refdop.nn.train import check_finite
from refdop.search.explored import ExploredStates


@dataclass(frozen=True)
class DQNParams(Validated):
    """DQN's own parameters (the `--set` keys dqn_*); Config holds the shared ones."""

    dqn_replay: int = param(10000, "DQN replay-buffer capacity, in transitions", lo=1)
    dqn_target_sync: int = param(100, "DQN Adam steps between target-network syncs", lo=1)
    dqn_eps_start: float = param(1.0, "DQN epsilon-greedy: epsilon at the first transition",
                                 lo=0.0, hi=1.0)
    dqn_eps_end: float = param(0.1, "DQN epsilon-greedy: final epsilon", lo=0.0, hi=1.0)
    dqn_eps_decay: int = param(2000, "DQN transitions over which epsilon falls linearly", lo=1)
    dqn_train_every: int = param(4, "DQN transitions per Adam step (Mnih et al.'s update "
                                 "frequency, 4)", lo=1)
    dqn_budget: int = param(0, "DQN transitions per iteration; 0 matches DOP's simulator calls "
                            "per iteration (refdop.algorithms.dqn.matched_budget)", lo=0)
    dqn_loss: str = param("l2", "DQN loss: 'l2' (DOP's Eq. 1) or 'huber' (Mnih et al.)",
                          choices=("l2", "huber"))


HUBER_DELTA = 1.0  # Mnih et al. clip the error term to [-1, 1]


def matched_budget(config) -> int:
    """Transitions per DQN iteration that match a DOP iteration's simulator calls.

        B = T * descents * H * (2 + M * rollout_cap)

    Each of DOP's T * descents * H executed search steps costs one execution, M
    roll-outs of at most rollout_cap steps, and at least one expansion (the argmax of
    Q is always a candidate; more candidates cost more, nodes already expanded cost
    nothing). So B counts every roll-out at full length and one expansion per step:
    1280 at nav's defaults (T=10, H=4, M=3, rollout_cap=10), against DOP's 1389 mean
    simulator calls per iteration (1284 to 1590) on nav, seed 0.
    """
    c = config
    return c.T * c.descents * c.H * (2 + c.M * c.rollout_cap)


def epsilon(t: int, start: float, end: float, decay: int) -> float:
    """Step 1's exploration rate at transition t = 0, 1, ... of the run (linear decay):

        eps_t = start + (end - start) * min(t / decay, 1)
    """
    return start + (end - start) * min(t / decay, 1.0)


def huber_td_loss(q: np.ndarray, actions: np.ndarray, y: np.ndarray,
                  delta: float = HUBER_DELTA) -> tuple[float, np.ndarray]:
    """Step 5 with Mnih et al.'s clipped error: the Huber loss of a mini-batch and dL/dQ.

        d_b = Q[b, a_b] - y_b
        L = 1/B sum_b (d_b^2 / 2  if |d_b| <= delta  else  delta (|d_b| - delta / 2))
        dL/dQ[b, a] = clip(d_b, -delta, delta) / B  if a == a_b else 0

    Equal to refdop.nn.qnet.l2_td_loss wherever every |d_b| <= delta.

    Parameters
    ----------
    q : ndarray, shape (B, A); actions : int (B,); y : float64 (B,), the targets

    Returns
    -------
    loss : float; dq : ndarray, shape (B, A), dtype of q
    """
    B = len(y)
    rows = np.arange(B)
    d = q[rows, actions].astype(np.float64) - y
    a = np.abs(d)
    loss = np.where(a <= delta, 0.5 * d * d, delta * (a - 0.5 * delta)).sum() / B
    dq = np.zeros_like(q)
    dq[rows, actions] = np.clip(d, -delta, delta) / B
    return float(loss), dq


def huber_loss_and_grads(net: QNetwork, batch, gamma: float, terminal: str,
                         target_net: QNetwork) -> tuple[float, dict[str, np.ndarray]]:
    """QNetwork.td_loss_and_grads with the Huber loss in place of Eq. 1's L2 (steps 4-5)."""
    y = net.td_targets(batch, gamma, terminal, target_net)
    # The same training forward/backward as QNetwork.loss_and_grads, another dL/dQ.
    q = net._train.forward(net.params, net._check_obs(batch.obs, "batch.obs"), train=True)
    loss, dq = huber_td_loss(q, np.asarray(batch.actions), y)
    return loss, net._train.backward(net.params, dq)


class DQN(Algorithm):
    """Mnih et al. 2015, Algorithm 1, on refdop's simulators (module docstring).

    Attributes
    ----------
    net : Q(.; theta), trained online; target : Q^(.; theta^-), synced every C Adam steps.
    replay : D (refdop.algorithms.replay.ReplayBuffer), capacity dqn_replay.
    budget : transitions per iteration (dqn_budget, or `matched_budget` when it is 0).
    steps : transitions taken so far in the run (the t of `epsilon`).
    updates : Adam steps so far.

    Randomness: streams.sim (start states, transitions), streams.search (step 1's
    draws: one uniform and one random action per transition, whatever Q says),
    streams.net_init (theta), streams.minibatch (step 3).
    """

    checkpoints = True

    def __init__(self, sim, config, params, streams, keys):
        super().__init__(sim, config, params, streams, keys)
        c = config
        self.net = QNetwork(obs_shape=sim.obs_shape, n_actions=sim.n_actions,
                            conv_filters=c.conv_filters, hidden=c.hidden, rng=streams.net_init)
        self.target = self.net.copy()                      # theta^- = theta
        self.opt = Adam(self.net.params, lr=c.lr, beta1=c.beta1, beta2=c.beta2,
                        eps=c.adam_eps, grad_clip=c.grad_clip)
        self.replay = ReplayBuffer(self.params.dqn_replay, sim.obs_shape)
        self.budget = self.params.dqn_budget or matched_budget(c)
        self.explored = ExploredStates()
        self.steps = self.updates = 0
        self._losses: list[float] = []
        self._greedy = QPolicy(self.net.copy(), sim)       # the policy of the last iteration

    # --- Algorithm 1 ------------------------------------------------------------------------
    def epsilon(self) -> float:
        p = self.params
        return epsilon(self.steps, p.dqn_eps_start, p.dqn_eps_end, p.dqn_eps_decay)

    def act(self, obs_u8: np.ndarray) -> int:
        """Step 1: epsilon-greedy in the live Q for the image obs_u8 (C, H, W)."""
        rng = self.streams.search
        explore = rng.random() < self.epsilon()
        random_action = int(rng.integers(0, self.sim.n_actions))
        if explore:
            return random_action
        q = self.net.q_values(to_float_obs(obs_u8[None]))[0]
        return int(np.argmax(q))

    def train_step(self, i: int) -> float:
        """Steps 3-6: one Adam step on a uniform mini-batch of D; the loss before it."""
        c = self.config
        batch = self.replay.sample(c.batch_size, self.streams.minibatch)
        if self.params.dqn_loss == "huber":
            loss, grads = huber_loss_and_grads(self.net, batch, c.gamma, c.terminal,
                                               self.target)
        else:
            loss, grads = self.net.td_loss_and_grads(batch, c.gamma, c.terminal,
                                                     target_net=self.target)
        check_finite(loss, grads, i, self.updates + 1)
        self.opt.step(grads)
        self.updates += 1
        if self.updates % self.params.dqn_target_sync == 0:            # 6) Q^ <- Q
            self.sync_target()
        return loss

    def sync_target(self) -> None:
        for name, p in self.net.params.items():
            np.copyto(self.target.params[name], p)

    def episode(self, i: int, max_steps: int) -> int:
        """One episode of at most max_steps transitions from s_1 ~ Delta; its length."""
        sim, env, c = self.sim, self.streams.sim, self.config
        s = sim.reset(env)
        self.explored.add(self.keys.key_fn(s[None]))
        obs = sim.observe_u8(s)
        for n in range(1, max_steps + 1):
            a = self.act(obs)                                           # 1)
            s, r, term = sim.step(s, a, env)                            # 2)
            next_obs = sim.observe_u8(s)
            self.replay.add(obs, a, r, next_obs, term)
            self.explored.add(self.keys.key_fn(s[None]))
            self.steps += 1
            due = self.steps % self.params.dqn_train_every == 0
            if due and len(self.replay) >= c.batch_size:
                self._losses.append(self.train_step(i))                 # 3-6)
            if term:
                return n
            obs = next_obs
        return max_steps

    # --- the Algorithm interface ----------------------------------------------------------
    def collect(self, i, tick):
        """`budget` transitions in episodes of at most eval_horizon steps; tick per episode."""
        self.explored.start_iteration()
        self._losses = []
        n = 0
        while n < self.budget:
            n += self.episode(i, min(self.config.eval_horizon, self.budget - n))
            tick()
        return n

    def update(self, i):
        """Nothing: DQN's Adam steps interleave with its transitions, inside `collect`."""

    def end_iteration(self, i):
        """pi^i(s) = argmax_a Q(s, a; theta), on a frozen copy (its Q cache stays valid)."""
        self._greedy = QPolicy(self.net.copy(), self.sim)

    def policy(self):
        return self._greedy

    def planner(self, i, descents=None):
        return GreedyPlanner(self.policy())

    def counters(self):
        e = self.explored
        return dict(states_explored=e.total, states_new=e.new_this_iteration,
                    states_generated=e.total, states_generated_new=e.new_this_iteration,
                    nodes_expanded=0, sim_calls=self.steps, candidates_mean=None,
                    dataset=len(self.replay),
                    loss=float(np.mean(self._losses)) if self._losses else None,
                    lam=None, updates=self.updates)

    def checkpoint(self):
        return self.net

    def q_values(self, states):
        return self._greedy.q(states)
