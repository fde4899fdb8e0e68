"""The walkthrough's static twin: Markdown with PNG figures (refdop.explain.figures).

    write_markdown(w, DIR)  ->  DIR/walkthrough-TASK.md, DIR/walkthrough-TASK/*.png and
                                DIR/walkthrough-TASK/data.json (every number, as embedded
                                in the page)

The same panels as the page, in the same order, from the same data dict; the stepper
becomes one section per depth step, each with the tree after it.
"""

from __future__ import annotations

import io
import json
import os

import numpy as np
from PIL import Image

from . import figures as F
from .layout import fmt, strip_legend
from .text import BY_ID, PANELS
from .widgets import is_nav

TOP = 12  # candidates listed per node (all of them are in data.json)


def _t(headers: list[str], rows: list[list]) -> str:
    def cell(x) -> str:
        return str(x).replace("|", "\\|")

    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def _vec(v) -> str:
    return "(" + ", ".join(fmt(x) for x in v) + ")"


def _head(pid: str, n: int) -> str:
    p = BY_ID[pid]
    code = ", ".join(f"`{c}`" for c in p.code)
    return f"## {n}. {p.title}\n\n> {p.quote}\n>\n> — *{p.where}*\n\nComputed by {code}.\n\n"


class _Figures:
    def __init__(self, folder: str, rel: str):
        self.folder, self.rel = folder, rel

    def __call__(self, name: str, png: bytes, alt: str) -> str:
        with open(os.path.join(self.folder, name), "wb") as fh:
            fh.write(png)
        return f"![{alt}]({self.rel}/{name})\n\n"


def _array(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def _step(s, k, d, fig) -> str:
    names, m = d["actions"], d["meta"]
    out = [f"### Descent {s['d'] + 1} of {m['D']}, depth {s['h']} of {m['H']}: node "
           f"{s['node']}\n\ns = {_vec(s['state'])}; a* = **{names[s['action']]}** → s' = "
           f"{_vec(s['s2'])}, r = {fmt(s['r'])}, terminal: {s['terminal']}.\n\n"]
    if "eq2" in s:
        e = s["eq2"]
        extra = (f"; the extra action **{names[e['extra']]}** (u_extra = {fmt(e['u_extra'])}, "
                 f"u_pick = {fmt(e['u_pick'])})" if e["extra"] is not None else "")
        out.append(f"Eq. 2 here: threshold {fmt(e['threshold'])}, {e['size']} admissible"
                   f"{extra}.\n\n")
    out.append(fig(f"step{k + 1}-eq3.png", F.scores_png(s, names, TOP),
                   f"Eq. 3 at node {s['node']}"))
    cand = sorted((a for a, mm in enumerate(s["mask"]) if mm),
                  key=lambda a: (-float(s["scores"][a]), -float(s["value"][a]), a))
    rows = [[("**" if a == s["action"] else "") + names[a] + ("**" if a == s["action"] else ""),
             fmt(s["value"][a]), s["eta"][a], fmt(s["bonus"][a]), fmt(s["scores"][a])]
            for a in cand[:TOP]]
    more = f" ({len(cand) - TOP} more in data.json)" if len(cand) > TOP else ""
    out.append(f"Eq. 3 over {len(cand)} candidates{more}; ties broken by Q, then u = "
               f"{fmt(s['u_tie'])}:\n\n" + _t(["action", "Q(s,a)", "η", "bonus e", "score"],
                                             rows) + "\n")
    if s["rollouts"]:
        out.append(f"Roll-outs from s' (M = {m['M']}):\n\n" + _t(
            ["m", "steps", "first actions", "return G_m"],
            [[i + 1, r["steps"], ", ".join(names[a] for a in r["actions"][:3]) + " ...",
              fmt(r["G"])] for i, r in enumerate(s["rollouts"])]) + "\n")
    else:
        out.append(f"s' is terminal: G = V(s') = {_vec(s['G'])}.\n\n")
    out.append("Backup, G_k = r_(k+1) + γ G_(k+1):\n\n" + _t(
        ["k", "node", "a_k", "r_(k+1)", "returns added", "η before → after"],
        [[b["k"], b["node"], names[b["action"]], fmt(b["reward"]),
          ", ".join(fmt(g) for g in b["returns"]), f"{b['eta_before']} → {b['eta_after']}"]
         for b in s["backup"]]) + "\n")
    f = d["frames"][k + 1]
    out.append(fig(f"tree{k + 1}.png", F.tree_png(f["tree"], names, f"Tree {f['label']}"),
                   f"the tree {f['label']}"))
    return "".join(out)


def _q(q: dict, names: list[str], fig) -> str:
    if q["theta"] is None:
        return "The search read no Q at s_t (a terminal s_t is not searched).\n\n"
    rows = [("Q_theta(s_t, a)", q["theta"])]
    if q["star"] is not None:
        rows.append(("exact Q*(s_t, a)", q["star"]))
    out = [f"argmax Q_θ = **{names[q['argmax']]}**" + (
        f"; argmax Q* = **{names[q['star_argmax']]}**" if q["star"] is not None else
        "; no exact Q* for this task") + ".\n\n",
        fig("q.png", F.values_png(rows, names), "Q_theta and Q*")]
    if not is_nav(names):
        out.append(_t(["a", "action"] + [t for t, _ in rows],
                      [[a, nm] + [fmt(v[a]) for _, v in rows] for a, nm in enumerate(names)])
                   + "\n")
    return "".join(out)


def markdown_text(w, rel: str, folder: str, out_dir: str = "DIR") -> str:
    """The Markdown of walkthrough `w`, writing its figures into `folder` (linked as rel/);
    `out_dir` is named in the command line it quotes."""
    d, im = w.data, w.images
    m, names, fig = d["meta"], d["actions"], _Figures(folder, rel)
    n = {p.id: i for i, p in enumerate(PANELS, start=1)}
    out = [f"# One iteration of DOP, step by step: {m['task']}\n\n"
           f"Generated by `{m['command']} --markdown --out {out_dir}` (refdop.explain); every "
           "number below is "
           f"the code's own, recorded from the real run, and all of them are in "
           f"[{rel}/data.json]({rel}/data.json). The page version, with a stepper: the same "
           f"command without `--markdown`. Seed {m['seed']}, iteration i = {m['iteration']}, "
           f"search call t = {m['step']} of T = {m['T']}: UCT_DOP(s_t, λ_i = {fmt(m['lam'])}, "
           f"ε_A = {fmt(m['eps_A'])}, {m['eps_mode']}), D = {m['D']}, H = {m['H']}, "
           f"M = {m['M']}, C = {fmt(m['C'])}, γ = {fmt(m['gamma'])}.\n\n"]
    st, q = d["state"], d["q"]
    out.append(_head("panel-state", n["panel-state"]))
    if st["before"] is not None:
        out.append(f"s_(t−1) = {_vec(st['before']['s'])}, a_(t−1) = "
                   f"**{names[st['before']['a']]}**; s_t = {_vec(st['s_t'])}.\n\n")
    out.append(fig("state.png", F.state_png(_array(im["obs"]), _array(im["render"])), "s_t"))
    out.append(_head("panel-q", n["panel-q"]))
    out.append(_q(q, names, fig))
    out.append(_head("panel-eq2", n["panel-eq2"]))
    e = d["eq2"]
    if e is not None:
        extra = (f" u_extra = {fmt(e['u_extra'])} < ε_A: the extra action is O[⌊u_pick·|O|⌋] "
                 f"with u_pick = {fmt(e['u_pick'])}, |O| = {e['outside']}: "
                 f"**{names[e['extra']]}**." if e["extra"] is not None else
                 f" u_extra = {fmt(e['u_extra'])}: no extra action.")
        out.append(f"λ_i = {fmt(e['lam'])}, max Q = {fmt(e['max_q'])}, threshold = "
                   f"**{fmt(e['threshold'])}**; {e['size']} of {len(names)} admissible "
                   f"({e['mode']} reading).{extra}\n\n")
        out.append(fig("eq2.png", F.eq2_png(e, q["theta"]), "Eq. 2"))
        mark = {a: ("x" if a == e["extra"] else "o" if mm else ".")
                for a, mm in enumerate(e["mask"])}
        out.append(fig("eq2-set.png", F.values_png([("admissible (outlined), pruned (washed "
                                                     "out), the extra action (orange, *)",
                                                     q["theta"])], names, mark), "the set"))
    else:
        out.append("No admissible set: s_t is terminal, so the search has nothing to do.\n\n")
    out.append(_head("panel-descents", n["panel-descents"]).replace(
        "\n\nComputed", f"\n\nPanel {n['panel-tree']} (*{PANELS[n['panel-tree'] - 1].title}*, "
        "computed by `refdop.explain.replay.replay`, the kernel rerun step by step and checked "
        "against the trace) follows each step.\n\nComputed"))
    out.append(strip_legend(len(names)).replace("Hover a cell for its numbers.", "") + "\n\n")
    f0 = d["frames"][0]
    out.append(fig("tree0.png", F.tree_png(f0["tree"], names, "Tree before the call"),
                   "the tree before the call"))
    for k, s in enumerate(d["steps"]):
        out.append(_step(s, k, d, fig))
    ex = d["executed"]
    out.append(_head("panel-executed", n["panel-executed"]))
    out.append(f"|D^(0:i)| = {ex['data_before']} before the call, {ex['data_after']} after "
               "Algorithm 1's line 3.\n\n" + _t(
                   ["#", "s", "a", "r", "s'", "terminal"],
                   [[i + 1, _vec(ex["states"][i]), names[a], fmt(ex["rewards"][i]),
                     _vec(ex["next_states"][i]), ex["terminals"][i]]
                    for i, a in enumerate(ex["actions"])]) + "\n")
    out.append(_head("panel-update", n["panel-update"]))
    u = d["update"]
    if u is None or not u["steps"]:
        out.append("No UPDATE ran.\n")
        return "".join(out)
    b = u["batch"]
    out.append(f"|D^(0:i)| = {u['n_data']}; {u['passes']} passes × {u['steps_per_pass']} "
               f"mini-batches = {u['steps']} Adam steps; mean loss {fmt(u['loss'])}.\n\n")
    out.append(fig("loss.png", F.loss_png(u["losses"], u["steps_per_pass"]), "the loss"))
    out.append("The first mini-batch (first 8 rows), y_b = r_b + γ max_a' Q(s'_b, a'):\n\n" + _t(
        ["b", "a_b", "r_b", "terminal", "max_a' Q(s'_b, a')", "y_b", "Q(s_b, a_b) before"],
        [[i + 1, names[a], fmt(b["rewards"][i]), b["terminals"][i], fmt(b["next_max"][i]),
          fmt(b["y"][i]), fmt(b["q_sa"][i])] for i, a in enumerate(b["actions"][:8])]) + "\n")
    out.append(fig("q-update.png", F.values_png([("Q_theta(s_t, a) before the UPDATE",
                                                  u["q_before"]),
                                                 ("after", u["q_after"])], names),
                   "Q before and after"))
    if not is_nav(names):
        out.append(_t(["a", "action", "Q before", "Q after"],
                      [[a, nm, fmt(u["q_before"][a]), fmt(u["q_after"][a])]
                       for a, nm in enumerate(names)]))
    return "".join(out)


def write_markdown(w, out_dir: str) -> str:
    """Write out_dir/walkthrough-TASK.md and its folder; returns the Markdown's path."""
    name = f"walkthrough-{w.data['meta']['task']}"
    folder = os.path.join(out_dir, name)
    os.makedirs(folder, exist_ok=True)
    text = markdown_text(w, name, folder, out_dir)
    with open(os.path.join(folder, "data.json"), "w", encoding="utf-8") as fh:
        json.dump(w.data, fh, separators=(",", ":"))
    path = os.path.join(out_dir, name + ".md")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return path
