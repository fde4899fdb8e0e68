"""The paper's claims (Sec. 4.2-4.4 and the learning of Fig. 3-5), as statistical tests.

Each claim is one or more full sentences of the paper, verbatim from its LaTeX source,
split into parts (reward, states, success, learning, ...). A part is one assertion
about a per-seed statistic x_s of a pair of algorithms (refdop.reproduce.paired: every
algorithm of one seed meets the same evaluation episodes), decided by a paired t-test:

    higher / lower       one-sided, H1: mean(x) > 0, or < 0
    comparable           TOST, H1: -COMPARABLE < mean(R_a - R_b) < COMPARABLE
    about x% fewer/more  TOST on the per-seed saving 1 - S_a/S_b (or excess S_a/S_b - 1):
                         H1: x - ABOUT < mean < x + ABOUT
    slightly fewer       TOST on the saving: H1: 0 < mean < SLIGHTLY
    similar number       TOST on log(S_a/S_b): H1: |mean| < log(1 + SIMILAR)
    fewer / more states  one-sided on log(S_a/S_b)
    improves             one-sided on R(last iteration) - R(iteration 1) of one algorithm

Each part has two p-values: that it holds (H1 above) and that the data contradict it (the
opposite: the other one-sided test; for an interval, the mean outside it). Its p is
min(1, 2 min(p_holds, p_contradicted)), and Holm's correction at ALPHA runs over the
parts of every claim of every task judged together; a part whose adjusted p is at most
ALPHA holds or is contradicted, whichever p was the smaller, and is not shown otherwise.

A claim is reproduced when every testable part holds; not reproduced when a part is
contradicted or a core part does not hold; partly when its core parts hold and some
other part is only not shown; untestable here when no part can be measured (the reason
is given); not tested when an algorithm it needs did not run or fewer than 2 seeds did.

Why a t-test and not the exact Wilcoxon signed-rank test (refdop.reproduce.paired has
both; the report shows Wilcoxon's p beside each part): with the paper's 10 seeds the
smallest one-sided p Wilcoxon can give is 2^-10 = 0.00098, and Holm's first threshold
over the ~35 parts is 0.05 / 35 / 2 = 0.0007 per side, so with Wilcoxon no part could
ever hold. Each per-seed number is a mean over 20 evaluation episodes, which makes the
t-test's normal errors a fair model.

The margins, fixed from the paper's words and the reward's scale before the held-out
data (benchmarks/bench_claims_heldout.py), one per word of the paper:

    COMPARABLE = 1.0  every task's reward is in [0, 1] per step over the 20-step
                      evaluation, so 1.0 is one step's full reward, 5% of the most an
                      algorithm can score. One margin for all tasks, as the paper uses one
                      word; on handover, where every planner scores 3-5, it is the larger
                      share of the scores.
    ABOUT = 0.15      the paper equates "typically half" with "~45%": 15 points is three
                      times its own slack, the farthest a reader still calls "about 45%".
    SIMILAR = 0.20    a factor of 1.2 either way: bars of a figure that look the same.
    SLIGHTLY = 0.25   "slightly reduced": fewer, by less than a quarter.
    FIRST = 3         "first / initial / few iterations": iterations 1-3, the first three
                      of nav's 10 and fetch's 7 (all of handover's 3).

Only algorithms whose registry role is 'paper' are ever a claim's subject or comparator
("every other algorithm" is refdop.algorithms.paper_algos(task)); reference planners and
diagnostics may appear in the tables, never in a verdict.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

from refdop import algorithms

ALPHA = 0.05
COMPARABLE = 1.0
ABOUT = 0.15
SIMILAR = 0.20
SLIGHTLY = 0.25
FIRST = 3

EACH, ALL = "*each*", "*all*"  # b of a part: one part per other algorithm, or all at once
VERDICTS = ("reproduced", "partly", "not reproduced", "untestable here", "not tested")
MEASURES = ("diff", "log-ratio", "saving", "excess", "gain", "over-floor")
TESTS = ("greater", "less", "within", "none")


@dataclass(frozen=True)
class Part:
    """One measurable assertion of a claim (see the module docstring).

    name: its topic ('reward', 'states', 'success', 'learning', 'policy', 'samples', ...).
    says: the assertion in words; {a} and {b} stand for the algorithms' labels.
    a: the subject algorithm. b: the other algorithm, EACH or ALL (the other algorithms
        of the task's figure), or '' for a's own numbers ('gain', 'over-floor').
    measure: x_s = A - B ('diff'), log(A / B), 1 - A / B ('saving'), A / B - 1 ('excess'),
        A(last) - A(iteration 1) ('gain'), A - the random policy's reward ('over-floor').
    test: 'greater' (H1: mean(x) > lo), 'less' (mean < hi), 'within' (lo < mean < hi),
        'none' for an untestable part, whose reason is `untestable`.
    col, when: the Series column, and 'last', or 'first' (the mean of iterations 1-FIRST).
    core: the claim stands or falls with it.
    """

    name: str
    says: str
    a: str = ""
    b: str = ""
    measure: str = "diff"
    test: str = "greater"
    lo: float = 0.0
    hi: float = 0.0
    col: str = "reward"
    when: str = "last"
    core: bool = True
    untestable: str = ""

    def __post_init__(self) -> None:
        if self.measure not in MEASURES or self.test not in TESTS:
            raise ValueError(f"part {self.name!r}: measure must be one of {MEASURES} and "
                             f"test one of {TESTS}")
        if (self.test == "none") != bool(self.untestable):
            raise ValueError(f"part {self.name!r}: an untestable part gives its reason, "
                             "and only it")

    @property
    def center(self) -> float:
        """The claimed value of mean(x): the bound, or the middle of the interval."""
        return {"greater": self.lo, "less": self.hi}.get(self.test, (self.lo + self.hi) / 2)

    def text(self) -> str:
        names = [self.b] if isinstance(self.b, str) else list(self.b)
        return self.says.format(a=algorithms.label(self.a),
                                b=", ".join(algorithms.label(n) for n in names if n))


def _when(when: str) -> str:
    return f"in iterations 1-{FIRST}" if when == "first" else "at the last iteration"


def higher(a, b, col="reward", when="last", core=True, name=None) -> Part:
    what = {"reward": "reward", "success": "success rate", "policy": "greedy policy's "
            "reward"}.get(col, col)
    return Part(name or col, f"{{a}}'s {what} is higher than {{b}}'s {_when(when)}", a, b,
                col=col, when=when, core=core)


def lower(a, b, col="reward", when="last", core=True, name=None) -> Part:
    p = higher(a, b, col, when, core, name)
    return replace(p, says=p.says.replace("higher", "lower"), test="less")


def comparable(a, b, core=True) -> Part:
    return Part("reward", f"{{a}}'s and {{b}}'s rewards are comparable (their difference "
                f"within ±{COMPARABLE:g})", a, b, test="within", lo=-COMPARABLE,
                hi=COMPARABLE, core=core)


def fewer_states(a, b, core=True, col="states", name="states") -> Part:
    return Part(name, "{a} explores fewer states than {b}" if col == "states" else
                f"{{a}} trains on fewer samples than {{b}} {_when('first')}", a, b,
                "log-ratio", "less", col=col, when="last" if col == "states" else "first",
                core=core)


def more_states(a, b, core=True) -> Part:
    return Part("states", "{a} explores more states than {b}", a, b, "log-ratio", "greater",
                col="states", core=core)


def about(a, b, x, fewer=True, core=False) -> Part:
    word = "fewer" if fewer else "more"
    return Part("states", f"{{a}} explores about {x:.0%} {word} states than {{b}} (within "
                f"±{ABOUT * 100:.0f} points)", a, b, "saving" if fewer else "excess",
                "within", x - ABOUT, x + ABOUT, col="states", core=core)


def slightly_fewer(a, b, core=True) -> Part:
    return Part("states", f"{{a}} explores slightly fewer states than {{b}} (between 0 and "
                f"{SLIGHTLY:.0%} fewer)", a, b, "saving", "within", 0.0, SLIGHTLY,
                col="states", core=core)


def similar_states(a, b, core=True) -> Part:
    m = math.log1p(SIMILAR)
    return Part("states", f"{{a}} and {{b}} explore a similar number of states (within a "
                f"factor {1 + SIMILAR:g})", a, b, "log-ratio", "within", -m, m, col="states",
                core=core)


def improves(a, col="reward", core=True) -> Part:
    what = "planner's reward (the figure's)" if col == "reward" else "greedy policy's reward"
    return Part("learning", f"{{a}}'s {what} is higher at the last iteration than at the "
                "first", a, "", "gain", "greater", col=col, core=core)


def effective(a, core=True) -> Part:
    return Part("policy", "{a}'s greedy policy is effective: its reward is above a uniformly "
                "random policy's on the same episodes", a, "", "over-floor", "greater",
                col="policy", core=core)


def untestable(name, says, reason) -> Part:
    return Part(name, says, test="none", untestable=reason, core=False)


@dataclass(frozen=True)
class Claim:
    """The paper's words on `task` (full sentences, LaTeX, verbatim), where they are, a
    short name for compact tables, and the parts (templates: EACH and ALL are expanded
    over the task's paper algorithms by `parts_of`)."""

    key: str
    task: str
    where: str
    short: str
    words: str
    parts: tuple[Part, ...]
    untestable: str = ""  # the reason, when the whole claim cannot be measured here
    note: str = ""  # what is known of the mechanism (no numbers: they are the parts')


TRADE_OFF = untestable("trade-off", "DQN and TD-search show a good trade-off between explored "
                       "states and reward", "no criterion: the paper does not say which "
                       "trade-off is good")
LEARNING = (r"\dop{} builds on $Q$-CP~\cite{Riccio2018}, which is an iterative algorithm that, "
            r"at each iteration $i$, (1) generates a new policy $\pi_i$ which improves "
            r"$\pi_{i-1}$ and (2) learns action values that are used at planning time to "
            r"reduce the search space.")


def _learning(task: str) -> Claim:
    return Claim(f"{task}-learning", task, "Sec. 3.2, Fig. " + {"nav": "3", "fetch": "4",
                 "handover": "5"}[task], "DOP's reward improves over the iterations",
                 LEARNING, (improves("dop"), improves("dop", "policy")),
                 note="learning needs training to exhaustion (`passes`, Ambiguity 18): with "
                 "one pass per UPDATE DOP's nav planner does not improve "
                 "(docs/readings-nav.md)")


CLAIMS = (
    Claim("nav-vanilla", "nav", "Sec. 4.2", "DOP vs vanilla-UCT: comparable reward, ~45% "
          "fewer states",
          r"On the other hand, if we consider \textit{vanilla-UCT} and \dop{} the algorithms "
          r"report comparable cumulative rewards. However, our algorithm is able to generate a "
          r"competitive policy with a reduced number of explored states -- typically half the "
          r"number of \textit{vanilla-UCT} ($\sim$45\% lower).",
          (comparable("dop", "vanilla-uct"), fewer_states("dop", "vanilla-uct"),
           about("dop", "vanilla-uct", 0.45)),
          note="the rewards depend on the planner's budget: at 10 or 30 descents per decision "
          "every nav planner saturates and their differences vanish (docs/readings-nav.md)"),
    Claim("nav-qcp", "nav", "Sec. 4.2", "Q-CP: lower reward, slightly fewer states than DOP",
          r"$Q$-CP obtains a lower cumulative reward while visiting a slightly reduced number "
          r"of states with respect to \dop.",
          (lower("qcp", "dop"), slightly_fewer("qcp", "dop")),
          note="a table knows nothing of unseen states: every action ties there and Eq. 2 "
          "admits all of them, so Q-CP expands as vanilla-UCT does (PAPER_NOTES.md, section "
          "6)"),
    Claim("nav-random", "nav", "Sec. 4.2", "random-UCT: the fewest states, performs poorly",
          r"The results show different behaviors for each of the algorithm: "
          r"\textit{random-UCT} reports a low number of explored states -- since it only "
          r"expands one random action at each UCT iteration -- but, as expected, it performs "
          r"poorly.",
          (fewer_states("random-uct", ALL), lower("random-uct", "dop"),
           lower("random-uct", "vanilla-uct")),
          note="with nav's shaped reward a few roll-outs from a handful of random actions "
          "already tell a good action from a bad one; random-UCT plans about as well as "
          "vanilla-UCT at every budget tried (docs/readings-nav.md)"),
    Claim("nav-competitive", "nav", "Sec. 4.2", "DQN, TD-search: no competitive policy early",
          r"Similarly, TD-search and DQN show a good trade-off between number explored states "
          r"and cumulative reward, however, they are not able to generate competitive policies "
          r"with few iterations and a reduced number of training samples.",
          (TRADE_OFF, lower("dqn", "dop", when="first"), lower("td-search", "dop", when="first"),
           lower("dqn", "dop", core=False), lower("td-search", "dop", core=False))),
    Claim("nav-complete", "nav", "Sec. 4.2", "DQN, TD-search: do not complete the task early",
          r"Finally, it is worth highlighting that, even if both DQN and TD-search present a "
          r"good trade-off between number of explored states and performance, they are not "
          r"able to complete the task since initial iterations.",
          (TRADE_OFF, lower("dqn", "dop", "success", "first"),
           lower("td-search", "dop", "success", "first"))),
    _learning("nav"),
    Claim("fetch-outperform", "fetch", "Sec. 4.3", "DOP outperforms every other algorithm "
          "from the first iterations",
          r"This scenario is key to highlight that our contribution is more suitable and "
          r"practical in robotic tasks with large state space. In fact, since first iterations "
          r"and with a reduced set of training samples, \dop{} is able to outperform other "
          r"algorithms that need a huge training set to learn competitive policies, e.g. DQN.",
          (untestable("suitability", "DOP is more suitable and practical in robotic tasks "
                      "with large state space", "no criterion: a judgement the next "
                      "sentence argues for"),
           higher("dop", EACH, when="first"),
           fewer_states("dop", "dqn", core=False, col="samples", name="samples"))),
    Claim("fetch-vanilla", "fetch", "Sec. 4.3", "vanilla-UCT: comparable reward, ~65% more "
          "states than DOP",
          r"Still, \textit{vanilla-UCT} shows comparable rewards, but the number of explored "
          r"states for this algorithm is $\sim$65\% larger than \dop{}.",
          (comparable("vanilla-uct", "dop"), more_states("vanilla-uct", "dop"),
           about("vanilla-uct", "dop", 0.65, fewer=False))),
    _learning("fetch"),
    Claim("handover-vanilla", "handover", "Sec. 4.4", "DOP keeps its improvements over "
          "vanilla-UCT; an effective policy from few examples",
          r"As expected, \dop{} preserves the same improvements over the \textit{vanilla-UCT} "
          r"and, also in this case, our algorithm generates an effective policy with a "
          r"remarkably reduced number of training examples.",
          (comparable("dop", "vanilla-uct"), fewer_states("dop", "vanilla-uct"),
           effective("dop"),
           untestable("samples", "DOP's training examples are remarkably few", "no "
                      "comparison: no algorithm of Fig. 5 trains on another number of "
                      "examples (vanilla-UCT trains nothing, Q-CP DOP's own)"))),
    Claim("handover-qcp", "handover", "Sec. 4.4", "DOP vs Q-CP: similar states, higher reward",
          r"Differently, when comparing \dop{} against $Q$-CP we notice a similar number of "
          r"explored states while \dop{} obtains higher cumulative rewards.",
          (similar_states("dop", "qcp"), higher("dop", "qcp")),
          note="Q-CP's table admits every action of an unseen state (as in nav-qcp): it "
          "explores as vanilla-UCT does, not as DOP does"),
    Claim("handover-generalization", "handover", "Sec. 4.4", "DOP's representation "
          "generalizes better than Q-CP's",
          r"This shows the improved generalization capabilities of our representation, that "
          r"is able to significantly improve performance while preserving sample complexity "
          r"of the original algorithm.", (),
          "an interpretation of the sentence before: its measurable content is judged there"),
    Claim("handover-real", "handover", "Sec. 4.4", "DOP-real: the policy on the real NAO",
          r"Finally, \dop{}-real shows the rewards obtained by transferring and rolling out "
          r"the policy in real settings. In this case, the reward values show that, even "
          r"though the robot does not perform as well as in simulation, it is still able to "
          r"complete the task being robust to the noise of the real-world deployment.", (),
          "DOP-real needs the real NAO robot; refdop has simulators only"),
    _learning("handover"),
)


def parts_of(claim: Claim) -> list[Part]:
    """The claim's parts with EACH expanded (one part per other paper algorithm of the
    task) and ALL bound to the tuple of the other paper algorithms."""
    out = []
    for p in claim.parts:
        others = tuple(x for x in algorithms.paper_algos(claim.task) if x != p.a)
        if p.b == EACH:
            out += [replace(p, b=o) for o in others]
        elif p.b == ALL:
            out.append(replace(p, b=others, says=p.says.replace("{b}", "every other "
                               "algorithm ({b})")))
        else:
            out.append(p)
    return out


def detex(words: str) -> str:
    """The LaTeX of a claim as Markdown text: the same words, without the markup."""
    text = re.sub(r"~\\cite\{[^}]*\}", "", words)
    text = re.sub(r"\\textit\{([^}]*)\}", r"*\1*", text)
    text = re.sub(r"\\dop(\{\})?", "DOP", text)
    text = (text.replace(r"$\sim$", "~").replace(r"\%", "%").replace(r"\pi", "π")
            .replace("--", "–"))
    return text.replace("$", "")
