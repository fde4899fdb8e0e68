"""The walkthrough as ONE self-contained HTML page: images inline (data: URIs), no
network, no framework; a small inline script steps through the frames (the descents'
depth steps), and without it every frame shows, one after the other. Every number on
the page comes from the data dict (refdop.explain.data), embedded as JSON in
<script type="application/json" id="refdop-data">.
"""

from __future__ import annotations

import json

from .images import data_uri
from .layout import fmt, strip_legend, svg, tree_shapes
from .text import BY_ID, PANELS
from .widgets import action_values, esc, loss_svg, sorted_q_svg, table

CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:0 auto;max-width:1180px;padding:0 18px;
color:#1b1b1b;background:#fafafa}
h1{font-size:22px;margin:18px 0 4px}h2{font-size:18px;margin:0 0 6px}h4{margin:8px 0 4px}
.panel{background:#fff;border:1px solid #ddd;border-radius:6px;padding:12px 16px;margin:14px 0}
blockquote.paper{margin:6px 0;padding:6px 12px;border-left:4px solid #c9a227;background:#fdf8e6}
blockquote.paper cite{display:block;font-size:12px;color:#6b5a1e;font-style:normal}
.code{font-size:12px;color:#444}.code code{background:#eef2f7;padding:1px 4px;border-radius:3px}
.meta{color:#444}.row{display:flex;gap:18px;flex-wrap:wrap;align-items:flex-start}
figure{margin:0}img{max-width:100%}figcaption{font-size:12px;color:#555}img.px{image-rendering:pixelated}
table{border-collapse:collapse;font-size:12px;margin:4px 0}
td,th{border:1px solid #ddd;padding:2px 5px;text-align:right}th{background:#f2f2f2}
table.grid td{width:38px;text-align:center}table.grid caption{font-weight:bold;font-size:12px}
.navgrids{display:flex;gap:8px;flex-wrap:wrap}.scale{font-weight:normal;font-size:12px;color:#666}
table.bars td.barcell{width:160px;text-align:left}
.bar{display:inline-block;height:9px;background:#1f4e96;vertical-align:middle}
td.pruned,tr.pruned td{opacity:.35}td.adm{outline:2px solid #1f4e96;outline-offset:-2px}
td.extra,tr.extra td{outline:2px dashed #e67e22;outline-offset:-2px}
td.chosen,tr.chosen td{font-weight:bold;text-decoration:underline}
tr.pick td{background:#fdebd0}.scroll{max-height:320px;overflow:auto;display:inline-block}
.stepper{display:none;position:sticky;top:0;z-index:5;background:#233;color:#fff;gap:12px;
padding:8px 12px;align-items:center;border-radius:0 0 6px 6px}
body.js .stepper{display:flex}.stepper button{font-size:14px;padding:3px 10px}
#frame-label{font-weight:bold}.frame{border-top:1px dashed #ccc;padding-top:8px;margin-top:8px}
"""

JS = """(function(){var fs=document.querySelectorAll('.frame'),n=0,cur=0,
lab=document.getElementById('frame-label'),pv=document.getElementById('prev'),
nx=document.getElementById('next');fs.forEach(function(f){n=Math.max(n,+f.dataset.frame+1);});
function show(k){cur=Math.max(0,Math.min(n-1,k));fs.forEach(function(f){
f.hidden=(+f.dataset.frame!==cur);});var f=document.querySelector('.frame[data-frame="'+cur+
'"]');lab.textContent='frame '+(cur+1)+' of '+n+': '+f.dataset.label;pv.disabled=cur===0;
nx.disabled=cur===n-1;}pv.onclick=function(){show(cur-1);};nx.onclick=function(){show(cur+1);};
document.addEventListener('keydown',function(e){if(e.key==='ArrowRight'||e.key==='n')
show(cur+1);else if(e.key==='ArrowLeft'||e.key==='p')show(cur-1);});
document.body.classList.add('js');show(0);})();"""


def _img(images, name, caption, width=None, pixel=False) -> str:
    if name not in images:
        return ""
    w = f' width="{width}"' if width else ""
    cls = ' class="px"' if pixel else ""
    return (f'<figure><img{cls}{w} alt="{esc(caption)}" src="{data_uri(images[name])}">'
            f"<figcaption>{esc(caption)}</figcaption></figure>")


def _panel(pid: str, n: int, body: str) -> str:
    p = BY_ID[pid]
    code = ", ".join(f"<code>{esc(c)}</code>" for c in p.code)
    return (f'<section class="panel" id="{pid}"><h2>{n}. {esc(p.title)}</h2>'
            f'<blockquote class="paper">{esc(p.quote)}<cite>{esc(p.where)}</cite></blockquote>'
            f'<p class="code">Computed by {code}.</p>{body}</section>')


def _vec(v) -> str:
    return "(" + ", ".join(fmt(x) for x in v) + ")"


def _state(d, images) -> str:
    st, names, m = d["state"], d["actions"], d["meta"]
    b = st["before"]
    how = ""
    if b is not None:
        pi = ("uniform random (π⁰)" if m["iteration"] == 1
              else f"argmax Q_θ of iteration {m['iteration'] - 1}")
        start = " (a fresh s₀ ~ Δ)" if b["after_reset"] else ""
        how = (f"<p>s_(t−1){start} = {_vec(b['s'])}; π^(i−1) is {pi}: it chose a = {b['a']} "
               f"<b>{esc(names[b['a']])}</b>, and the simulator's step gave s_t.</p>")
    return (how + '<div class="row">'
            + _img(images, "prev", "s_(t−1), render_rgb") + _img(
                images, "obs", f"observe_u8(s_t): the network's input, "
                f"{'×'.join(map(str, st['obs_shape']))}, enlarged", 256, True)
            + _img(images, "render", "render_rgb(s_t), for people") + "</div>"
            f"<p>s_t = {_vec(st['s_t'])} (state key {st['key']}; terminal: {st['terminal']}). "
            f"{len(names)} actions, named as in the paper (sim.action_names).</p>")


def _q(d) -> str:
    q, names = d["q"], d["actions"]
    if q["theta"] is None:
        return "<p>The search read no Q at s_t (a terminal s_t is not searched).</p>"
    cols = [("Q_θ(s_t, a)", q["theta"], {q["argmax"]: {"chosen"}})]
    txt = f"<p>argmax Q_θ = {q['argmax']} <b>{esc(names[q['argmax']])}</b> (underlined)"
    if q["star"] is not None:
        cols.append(("exact Q*(s_t, a)", q["star"], {q["star_argmax"]: {"chosen"}}))
        txt += (f"; argmax Q* = {q['star_argmax']} <b>{esc(names[q['star_argmax']])}</b> "
                f"(value iteration, residual {fmt(q['star_residual'])})")
    else:
        txt += ". No exact Q* here: this task's state space cannot be enumerated"
    return txt + ".</p>" + action_values(cols, names, {q["argmax"]: {"chosen"}})


def _marks(mask, thresholded, extra, chosen) -> dict[int, set]:
    out = {a: {"adm" if m else "pruned"} for a, m in enumerate(mask)}
    if extra is not None:
        out[extra].add("extra")
    if chosen is not None:
        out[chosen].add("chosen")
    return out


def _eq2_text(e, names) -> str:
    add = "+ ε_A " if e["mode"] == "offset" else ""
    s = (f"λ_i = {fmt(e['lam'])}, max_a Q = {fmt(e['max_q'])}, threshold λ·max Q {add}= "
         f"<b>{fmt(e['threshold'])}</b>; {e['size']} of {len(names)} actions admissible "
         f"(every maximiser always is). Reading of ε_A = {fmt(e['eps_A'])}: {e['mode']}.")
    if e["mode"] == "probability":
        if e["extra"] is not None:
            s += (f" u_extra = {fmt(e['u_extra'])} &lt; ε_A, so one action outside the set "
                  f"joins it: O[⌊u_pick·|O|⌋] with u_pick = {fmt(e['u_pick'])}, |O| = "
                  f"{e['outside']}: position {e['extra_position']}, action {e['extra']} "
                  f"<b>{esc(names[e['extra']])}</b>.")
        else:
            s += f" u_extra = {fmt(e['u_extra'])} &gt;= ε_A (or nothing outside): no extra action."
    return f"<p>{s}</p>"


def _eq2(d) -> str:
    e = d["eq2"]
    if e is None:
        return "<p>No admissible set (terminal s_t, or a rule without Eq. 2).</p>"
    names = d["actions"]
    chosen = d["steps"][0]["action"] if d["steps"] else None
    return (_eq2_text(e, names) + sorted_q_svg(d["q"]["theta"], e["mask"], e["thresholded"],
                                               e["threshold"], e["max_q"], e["extra"])
            + action_values([("Q_θ(s_t, a): outlined = admissible, faded = pruned, dashed = "
                              "the extra action, underlined = a*", d["q"]["theta"])], names,
                            _marks(e["mask"], e["thresholded"], e["extra"], chosen)))


def _scores_table(s, names) -> str:
    cand = [a for a, m in enumerate(s["mask"]) if m]
    cand.sort(key=lambda a: (-float(s["scores"][a]), -float(s["value"][a]), a))
    rows = []
    for a in cand:
        rows.append(([str(a), esc(names[a]), fmt(s["value"][a]), str(s["eta"][a]),
                      fmt(s["bonus"][a]), fmt(s["scores"][a]),
                      "yes" if s["expanded"][a] else ""], "pick" if a == s["action"] else ""))
    n_out = len(names) - len(cand)
    return (f"<p>Eq. 3 over the {len(cand)} candidates ({n_out} pruned: score −inf); "
            f"a* = {s['action']} <b>{esc(names[s['action']])}</b> (ties: by Q, then "
            f"u = {fmt(s['u_tie'])}).</p><div class=\"scroll\">"
            + table(["a", "action", "Q(s,a)", "η(s,a)", "bonus e", "score Q+e",
                     "expanded now"], rows) + "</div>")


def _step(s, k, d, images) -> str:
    names, m = d["actions"], d["meta"]
    eq2 = _eq2_text(s["eq2"], names) if "eq2" in s else ""
    ros = [[str(i + 1), str(r["steps"]), esc(", ".join(names[a] for a in r["actions"])),
            esc(", ".join(fmt(x, 3) for x in r["rewards"])), str(r["terminal"]), fmt(r["G"])]
           for i, r in enumerate(s["rollouts"])]
    ro = (table(["m", "steps", "actions", "rewards", "terminal", "return G_m"], ros)
          if ros else f"<p>s' is terminal: no roll-out; G = V(s') = {_vec(s['G'])}.</p>")
    back = [[str(b["k"]), str(b["node"]), esc(names[b["action"]]), fmt(b["reward"]),
             esc(", ".join(fmt(g) for g in b["returns"])),
             f"{b['eta_before']} → {b['eta_after']}", fmt(b["sum_after"])] for b in s["backup"]]
    prev = "render" if s["h"] == 1 else f"s2_{k - 1}"
    return (f"<h3>Descent {s['d'] + 1} of {m['D']}, depth {s['h']} of {m['H']}: node "
            f"{s['node']}</h3><div class=\"row\">"
            + _img(images, prev, "s at this node", 128)
            + _img(images, f"s2_{k}", "s' after a*", 128)
            + f"<div><p>s = {_vec(s['state'])}<br>a* = {esc(names[s['action']])} → s' = "
              f"{_vec(s['s2'])}, r = {fmt(s['r'])}, terminal: {s['terminal']}</p>{eq2}</div></div>"
            + _scores_table(s, names)
            + f"<h4>Roll-outs from s' (M = {m['M']}, ε-greedy on π^(i−1), γ = {fmt(m['gamma'])})"
              "</h4>" + ro
            + "<h4>Backup along the path: G_k = r_(k+1) + γ·G_(k+1), η(n_k, a_k) += M</h4>"
            + table(["k", "node n_k", "a_k", "r_(k+1)", "returns added G_k", "η", "sum after"],
                    back))


def _frames(d, images, which: str) -> str:
    out = [f"<p>{esc(strip_legend(len(d['actions'])))}</p>"] if which == "tree" else []
    for k, f in enumerate(d["frames"]):
        if which == "tree":
            shapes, w, h = tree_shapes(f["tree"], d["actions"], f"Tree {f['label']}")
            body = svg(shapes, w, h)
        elif k == 0:
            body = ("<p>Before the call. The tree persists across calls (nodes keyed by "
                    "state): the root's statistics are what earlier calls left. Step with "
                    "the buttons above, or the arrow keys.</p>")
        else:
            body = _step(d["steps"][k - 1], k - 1, d, images)
        out.append(f'<div class="frame" data-frame="{k}" data-label="{esc(f["label"])}">'
                   f"{body}</div>")
    return "".join(out)


def _executed(d) -> str:
    ex, names = d["executed"], d["actions"]
    rows = [[str(i + 1), _vec(ex["states"][i]), esc(names[a]), fmt(ex["rewards"][i]),
             _vec(ex["next_states"][i]), str(ex["terminals"][i])]
            for i, a in enumerate(ex["actions"])]
    grow = (f"|D^(0:i)| = {ex['data_before']} before the call, {ex['data_after']} after line 3"
            if ex["data_after"] is not None else f"|D^(0:i)| = {ex['data_before']}")
    return (f"<p>The root's executed action a*_1 and every executed step of every descent "
            f"({len(rows)} transitions) join D^i. {grow}. The trajectory itself goes on "
            "with π^(i−1) (Algorithm 1, line 1).</p>"
            + table(["#", "s", "a", "r", "s'", "terminal"], rows))


def _update(d) -> str:
    u, names = d["update"], d["actions"]
    if u is None:
        return "<p>No UPDATE was recorded.</p>"
    if not u["steps"]:
        return "<p>D^(0:i) was empty: the UPDATE was skipped.</p>"
    b = u["batch"]
    rows = [[str(i + 1), esc(names[a]), fmt(b["rewards"][i]), str(b["terminals"][i]),
             fmt(b["next_max"][i]), fmt(b["y"][i]), fmt(b["q_sa"][i])]
            for i, a in enumerate(b["actions"])]
    return (f"<p>|D^(0:i)| = {u['n_data']} transitions; {u['passes']} passes × "
            f"{u['steps_per_pass']} mini-batches of at most {u['batch_size']} = {u['steps']} "
            f"Adam steps; mean loss {fmt(u['loss'])}.</p>"
            + loss_svg(u["losses"], u["steps_per_pass"])
            + "<h4>The first mini-batch: y_b = r_b + γ max_a' Q_θ(s'_b, a') "
              "(r_b/(1−γ) at a terminal s' when absorbing)</h4><div class=\"scroll\">"
            + table(["b", "a_b", "r_b", "terminal", "max_a' Q(s'_b, a')", "y_b",
                     "Q(s_b, a_b) before"], rows) + "</div>"
            + "<h4>Q_θ(s_t, ·) before and after the UPDATE</h4>"
            + action_values([("before", u["q_before"]), ("after", u["q_after"])], names))


def page(d: dict, images: dict[str, bytes]) -> str:
    """The HTML text of the walkthrough of data dict `d` with PNGs `images`."""
    m = d["meta"]
    blob = json.dumps(d, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    head = (f"<h1>One iteration of DOP, step by step: {esc(m['task'])}</h1><p class=\"meta\">"
            f"Seed {m['seed']}, iteration i = {m['iteration']}, search call t = {m['step']} of "
            f"T = {m['T']}: UCT_DOP(s_t, λ_i = {fmt(m['lam'])}, ε_A = {fmt(m['eps_A'])}) with "
            f"D = {m['D']} descent(s) of depth H = {m['H']}, M = {m['M']}, C = {fmt(m['C'])}, "
            f"γ = {fmt(m['gamma'])}; then that iteration's UPDATE. Every number is the code's "
            f"own, recorded from the real run. <code>{esc(m['command'])}</code></p><nav>"
            + " · ".join(f'<a href="#{p.id}">{esc(p.title)}</a>' for p in PANELS) + "</nav>")
    bodies = {"panel-state": _state(d, images), "panel-q": _q(d), "panel-eq2": _eq2(d),
              "panel-descents": _frames(d, images, "steps"),
              "panel-tree": _frames(d, images, "tree"), "panel-executed": _executed(d),
              "panel-update": _update(d)}
    panels = []
    for n, p in enumerate(PANELS, start=1):
        if p.id == "panel-descents":  # the stepper sticks while its two panels scroll by
            panels.append('<div class="stepped"><div class="stepper"><button id="prev">'
                          '◀ previous</button><span id="frame-label"></span><button id="next">'
                          "next ▶</button><span>(arrow keys)</span></div>")
        panels.append(_panel(p.id, n, bodies[p.id]))
        if p.id == "panel-tree":
            panels.append("</div>")
    return ("<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>DOP walkthrough: {esc(m['task'])}</title><style>{CSS}</style></head><body>"
            + head + "".join(panels)
            + f'<script type="application/json" id="refdop-data">{blob}</script>'
            + f"<script>{JS}</script></body></html>")
