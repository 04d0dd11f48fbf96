"""The dashboard's Jinja2 templates, style sheet and script (kept in code: no build step).

Templates autoescape everything: sweep names, descriptions, labels and parameter values from
the store reach the page as text, never as markup. The only unescaped strings are the SVG
charts, which :mod:`cotrainctl.dashboard.svg` builds with every label escaped.
"""

from __future__ import annotations

import json

from jinja2 import DictLoader, Environment, select_autoescape

CSS = """
:root { --fg:#1d232a; --muted:#6b7280; --line:#d8dde3; --bg:#f6f7f9; --card:#fff; }
* { box-sizing: border-box; }
body { margin:0; font:14px/1.45 system-ui, -apple-system, "DejaVu Sans", sans-serif;
       color:var(--fg); background:var(--bg); }
header { background:#1d3557; color:#fff; padding:8px 20px; display:flex; gap:18px;
         align-items:center; }
header a { color:#fff; text-decoration:none; font-weight:600; }
header .live { margin-left:auto; font-size:12px; opacity:.85; }
main { padding:16px 20px; max-width:1400px; }
h1 { font-size:20px; margin:4px 0 2px; } h2 { font-size:16px; margin:18px 0 6px; }
.muted { color:var(--muted); } .desc { margin:0 0 8px; }
.card { background:var(--card); border:1px solid var(--line); border-radius:6px;
        padding:12px 14px; margin:0 0 14px; }
table { border-collapse:collapse; font-size:13px; }
th, td { border-bottom:1px solid var(--line); padding:3px 8px; text-align:right; }
th:first-child, td:first-child { text-align:left; }
td.num { font-variant-numeric: tabular-nums; } td.text, th.text { text-align:left; }
.bar { height:10px; background:#e5e7eb; border-radius:5px; overflow:hidden; width:320px;
       display:inline-block; vertical-align:middle; }
.bar > span { display:block; height:100%; background:#2a9d8f; }
pre.log { background:#111827; color:#e5e7eb; padding:8px; border-radius:4px; max-height:260px;
          overflow:auto; font-size:12px; white-space:pre-wrap; }
.tag { background:#e0e7ff; border-radius:3px; padding:0 5px; margin-right:4px; font-size:12px; }
.st-succeeded { background:#2a9d8f; } .st-failed { background:#e63946; }
.st-running { background:#1e90ff; } .st-ready { background:#8ecae6; }
.st-pending { background:#ced4da; } .st-interrupted { background:#f4a261; }
.st-cancelled { background:#b5838d; }
.grid td { vertical-align:top; text-align:left; }
.tile { display:inline-block; min-width:54px; height:32px; margin:1px; border-radius:3px;
        color:#fff; font-size:11px; line-height:14px; text-align:center; text-decoration:none;
        padding:2px 3px 0; vertical-align:top; }
.tile .t1 { display:block; font-weight:600; }
.tile .t2 { display:block; font-size:10px; opacity:.92; white-space:nowrap; }
.tile.low-n { outline:2px dashed rgba(0,0,0,.55); outline-offset:-2px; }
.lown { font-size:11px; background:#fde68a; color:#713f12; border-radius:3px; padding:0 4px; }
.grid.by-success .tile { background:var(--sc, #ced4da); }
svg.parallel .pc-axis { stroke:#6b7280; stroke-width:1.2; }
svg.parallel text.tick { paint-order:stroke; stroke:#fff; stroke-width:3px; }
svg.parallel .pc-line { opacity:.8; } svg.parallel .pc-line:hover { stroke-width:4; opacity:1; }
.pick label { display:inline-block; margin:1px 6px 1px 0; font-size:12px; white-space:nowrap; }
.legend span { display:inline-block; padding:0 6px; margin-right:4px; color:#fff;
               border-radius:3px; font-size:12px; }
button.mode { font-size:12px; } button.mode.on { font-weight:700; }
.charts { display:flex; flex-wrap:wrap; gap:10px; }
svg.chart { background:#fff; border:1px solid var(--line); border-radius:4px; }
svg.chart .plot { fill:none; stroke:#9aa3ad; } svg.chart .grid { stroke:#eceff3; }
svg.chart .axis { stroke:#9aa3ad; } svg.chart text { font-size:11px; fill:#374151; }
svg.chart .chart-title { font-size:13px; font-weight:600; }
svg.chart .errorbar { stroke-width:1.4; }
.videos { display:flex; flex-wrap:wrap; gap:10px; }
.videos figure { margin:0; } .videos img { max-width:420px; border:1px solid var(--line); }
.videos figcaption { font-size:12px; color:var(--muted); }
.ok { color:#2a9d8f; } .bad { color:#e63946; }
"""

#: what a tile without trials shows for its state
SHORT_STATE = {"pending": "wait", "ready": "ready", "running": "run", "succeeded": "done",
               "failed": "fail", "interrupted": "intr", "cancelled": "cncl"}

JS = """
(function () {
  "use strict";
  var body = document.body, url = body.dataset.poll, every = 1000 * parseFloat(body.dataset.pollS || "2");
  var live = document.getElementById("live"), timer = null;
  var SHORT = %SHORT%;
  function hue(rate) { return "hsl(" + Math.round(120 * rate) + ",62%,42%)"; }
  function applyTiles(tiles) {
    for (var i = 0; i < tiles.length; i++) {
      var t = tiles[i];
      var el = document.querySelector('.tile[data-cell="' + t.cell + '"][data-role="' + t.role + '"]');
      if (!el) { continue; }
      el.className = "tile st-" + t.state;
      el.dataset.state = t.state;
      var text = t.success_rate === null ? (SHORT[t.state] || t.state) : Math.round(100 * t.success_rate) + "%";
      var first = el.querySelector(".t1"), second = el.querySelector(".t2");
      if (first && first.textContent !== text) { first.textContent = text; }
      if (second && second.textContent !== t.detail) { second.textContent = t.detail; }
      el.classList.toggle("low-n", !!t.low_n);
      var label = el.title.split(" \u2014 ")[0];
      el.title = t.success_rate === null ? label : label + " \u2014 " + t.stats;
      if (t.success_rate === null) { el.style.removeProperty("--sc"); }
      else { el.style.setProperty("--sc", hue(t.success_rate)); }
    }
  }
  function apply(data) {
    var fragments = data.fragments || {};
    Object.keys(fragments).forEach(function (id) {
      var el = document.getElementById(id);
      if (el && el.innerHTML !== fragments[id]) { el.innerHTML = fragments[id]; }
    });
    if (data.grid && data.grid.tiles) { applyTiles(data.grid.tiles); }
  }
  function tick() {
    if (document.hidden) { schedule(); return; }
    fetch(url, {credentials: "same-origin", cache: "no-store"}).then(function (r) {
      if (!r.ok) { throw new Error("HTTP " + r.status); }
      return r.json();
    }).then(function (data) {
      apply(data);
      if (data.poll_s) { every = 1000 * data.poll_s; }
      body.dataset.updates = String(1 + parseInt(body.dataset.updates || "0", 10));
      if (live) { live.textContent = "live \\u00b7 updated " + new Date().toLocaleTimeString(); }
    }).catch(function (e) {
      if (live) { live.textContent = "offline (" + e.message + ")"; }
    }).then(schedule);
  }
  function schedule() { clearTimeout(timer); timer = setTimeout(tick, every); }
  document.querySelectorAll("button.mode").forEach(function (b) {
    b.addEventListener("click", function () {
      var grid = document.getElementById("grid");
      grid.classList.remove("by-state", "by-success");
      grid.classList.add(b.dataset.mode);
      document.querySelectorAll("button.mode").forEach(function (o) { o.classList.toggle("on", o === b); });
    });
  });
  if (url) { schedule(); }
})();
"""

JS = JS.replace("%SHORT%", json.dumps(SHORT_STATE))

BASE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{% block title %}cotrainctl dashboard{% endblock %}</title>
<link rel="stylesheet" href="/static/dashboard.css"></head>
<body data-poll="{{ poll_url or '' }}" data-poll-s="{{ poll_s }}" data-updates="0">
<header><a href="/">cotrainctl dashboard</a><span class="muted">{{ store_label }}</span>
<span class="live" id="live">{% if poll_url %}live{% endif %}</span></header>
<main>{% block main %}{% endblock %}</main>
<script src="/static/dashboard.js"></script>
</body></html>
"""

MACROS = """
{% macro age(seconds) -%}
{%- if seconds is none %}-{% elif seconds < 90 %}{{ '%.0f' % seconds }}s
{%- elif seconds < 5400 %}{{ '%.0f' % (seconds / 60) }}m{% else %}{{ '%.1f' % (seconds / 3600) }}h{% endif -%}
{%- endmacro %}

{% macro counts_table(counts, states) -%}
<table class="counts"><tr><th>kind</th>{% for s in states %}<th>{{ s }}</th>{% endfor %}<th>total</th></tr>
{% for kind in counts | sort %}<tr><td>{{ kind }}</td>
{% for s in states %}<td class="num">{{ counts[kind].get(s, '') }}</td>{% endfor %}
<td class="num">{{ counts[kind].values() | sum }}</td></tr>{% endfor %}
</table>
{%- endmacro %}

{% macro summary(s, states, now) -%}
<p><span class="bar"><span style="width:{{ '%.1f' % (100 * s.progress) }}%"></span></span>
 {{ s.done }}/{{ s.n_tasks }} tasks done ({{ '%.0f' % (100 * s.progress) }}%)
 {% for state, n in s.totals | dictsort %}<span class="tag st-{{ state }}" style="color:#fff">{{ state }} {{ n }}</span>{% endfor %}</p>
<p class="eta">ETA: {% if not s.eta.remaining %}finished
{%- elif s.eta.seconds is none %}unknown (no finished attempt yet){% else %}{{ age(s.eta.seconds) }}
 at parallelism {{ '%.1f' % s.eta.parallelism }}{% endif %}
{%- if s.eta.unknown %} <span class="muted">(not timed yet: {{ s.eta.unknown | join(', ') }})</span>{% endif %}
{%- if s.eta.mean_s %} <span class="muted">· mean task time: {% for k, v in s.eta.mean_s | dictsort %}{{ k }} {{ age(v) }}{% if not loop.last %}, {% endif %}{% endfor %}</span>{% endif %}</p>
{{ counts_table(s.counts, states) }}
{%- endmacro %}

{% macro failures(items) -%}
{% for f in items %}<details class="failure"><summary class="bad">failed {{ f.kind }}
 <a href="/policies/{{ f.id }}">{{ f.id[:12] }}</a> after {{ f.attempts }} attempt(s): {{ f.label }}</summary>
<pre class="log">{{ f.log_tail }}</pre></details>{% endfor %}
{%- endmacro %}

{% macro running_table(items, now) -%}
{% if items %}<table class="running"><tr><th>task</th><th class="text">what</th><th>attempt</th><th>age</th>
<th>heartbeat</th><th>progress</th><th class="text">info</th></tr>
{% for r in items %}<tr><td><a href="/policies/{{ r.id }}">{{ r.id[:12] }}</a></td><td class="text">{{ r.label or r.kind }}</td>
<td class="num">{{ r.attempt }}</td><td class="num">{{ age(now - r.started_at) }}</td>
<td class="num">{% if r.heartbeat_at %}{{ age(now - r.heartbeat_at) }} ago{% else %}-{% endif %}</td>
<td>{% if r.total %}<span class="bar" style="width:120px"><span style="width:{{ '%.1f' % (100 * r.done / r.total) }}%"></span></span> {{ r.done | int }}/{{ r.total | int }}{% else %}-{% endif %}</td>
<td class="text">{% for k, v in r.info | dictsort %}{{ k }}={{ v }} {% endfor %}</td></tr>{% endfor %}
</table>{% else %}<p class="muted">nothing running</p>{% endif %}
{%- endmacro %}
"""

SWEEPS_FRAGMENT = """{% import "macros.html" as m %}
{% for s in sweeps %}<section class="card sweep" data-sweep="{{ s.name }}">
<h2><a href="/sweeps/{{ s.name | q }}">{{ s.name }}</a>
{% for t in s.tags %}<span class="tag">{{ t }}</span>{% endfor %}</h2>
{% if s.description %}<p class="desc">{{ s.description }}</p>{% endif %}
{% if s.note %}<p class="muted">{{ s.note }}</p>{% endif %}
{{ m.summary(s, states, now) }}
{{ m.failures(s.failures) }}
</section>{% else %}<p>no sweeps in the store yet; start one with: <code>cotrainctl run RECIPE</code></p>{% endfor %}
"""

INDEX = """{% extends "base.html" %}
{% block main %}<h1>Sweeps</h1><div id="sweeps">{% include "sweeps_fragment.html" %}</div>{% endblock %}
"""

SWEEP_SUMMARY = """{% import "macros.html" as m %}{{ m.summary(s, states, now) }}"""
SWEEP_RUNNING = """{% import "macros.html" as m %}{{ m.running_table(running, now) }}"""
SWEEP_FAILURES = """{% import "macros.html" as m %}{{ m.failures(s.failures) }}
{%- if not s.failures %}<p class="muted">no failed task</p>{% endif %}"""

SWEEP = """{% extends "base.html" %}{% import "macros.html" as m %}
{% block title %}{{ s.name }} · cotrainctl{% endblock %}
{% block main %}<h1>{{ s.name }} {% for t in s.tags %}<span class="tag">{{ t }}</span>{% endfor %}</h1>
{% if s.description %}<p class="desc">{{ s.description }}</p>{% endif %}
<p><a href="/sweeps/{{ s.name | q }}/report">report</a> (built from the store on demand) ·
<a href="/sweeps/{{ s.name | q }}/compare">compare curves</a> ·
<a href="/sweeps/{{ s.name | q }}/parallel">parallel coordinates</a></p>
<div class="card" id="summary">{% include "sweep_summary.html" %}</div>
<h2>Cells</h2>
<p>colour by <button class="mode on" data-mode="by-state">state</button>
<button class="mode" data-mode="by-success">success rate</button>
<span class="legend">{% for st in states %}<span class="st-{{ st }}">{{ st }}</span>{% endfor %}</span></p>
<p class="muted">A tile: the success rate s/n at the evaluation's best checkpoint, then s/n ± SE
in percentage points (SE = sqrt(p̃(1−p̃)/n), p̃ = (s+1)/(n+2), as the report's separation rule);
a dashed outline marks fewer than {{ low_n }} trials.</p>
<div class="card"><table class="grid by-state" id="grid"><tr><th>cell</th>
{% for a in grid.alphas %}<th>α={{ a }}</th>{% endfor %}</tr>
{% for row in grid.rows %}<tr><td>{{ row.label }}<br><a class="muted" href="/sweeps/{{ s.name | q }}/compare?
{%- for indices in row.columns.values() %}{% for i in indices %}cell={{ i }}&amp;{% endfor %}{% endfor %}metric=train_loss">overlay curves</a></td>{% for a in grid.alphas %}<td>
{{ tiles_html(grid, row.columns.get(a, [])) }}</td>{% endfor %}</tr>{% endfor %}
</table>{% if not grid.rows %}<p class="muted">this sweep has no cells</p>{% endif %}</div>
<h2>Running</h2><div class="card" id="running">{% include "sweep_running.html" %}</div>
<h2>Failures</h2><div id="failures">{% include "sweep_failures.html" %}</div>
{% endblock %}
"""

POLICY_LIVE = """{% import "macros.html" as m %}
<p>state <span class="tag st-{{ p.state }}" style="color:#fff">{{ p.state }}</span>
{% if p.running %} attempt {{ p.running.attempt }}, started {{ m.age(now - p.running.started_at) }} ago,
heartbeat {% if p.running.heartbeat_at %}{{ m.age(now - p.running.heartbeat_at) }} ago{% else %}-{% endif %}
{% if p.running.total %}· <span class="bar" style="width:160px"><span style="width:{{ '%.1f' % (100 * p.running.done / p.running.total) }}%"></span></span>
 step {{ p.running.done | int }}/{{ p.running.total | int }}{% endif %}
{% for k, v in p.running.info | dictsort %} {{ k }}={{ v }}{% endfor %}{% endif %}</p>
<div class="charts">{% for chart in charts %}{{ chart | safe }}{% endfor %}</div>
<h2>Checkpoints</h2>
{% if p.checkpoints %}<table class="checkpoints"><tr><th>evaluation</th><th>checkpoint</th><th>step</th>
<th>s/n</th><th>success</th><th>p̃</th><th>± SE</th><th>action MSE</th><th>± SE</th><th>test loss</th></tr>
{% for c in p.checkpoints %}<tr class="checkpoint{{ ' low-n' if c.rate.low_n else '' }}"><td>{{ c.eval_id[:12] }}{% if c.real %} (real){% endif %}</td><td>{{ c.checkpoint }}</td>
<td class="num">{{ c.step if c.step is not none else '-' }}</td><td class="num">{{ c.rate.counts }}{% if c.rate.low_n %} <span class="lown">low n</span>{% endif %}</td>
<td class="num">{{ percent(c.success_rate) if c.success_rate is not none else '-' }}</td>
<td class="num">{{ percent(c.smoothed_rate) if c.smoothed_rate is not none else '-' }}</td>
<td class="num">{{ percent(c.success_se) if c.success_se is not none else '-' }}</td>
<td class="num">{{ '%.4g' % c.action_mse if c.action_mse is not none else '-' }}</td>
<td class="num">{{ '%.2g' % c.action_mse_se if c.action_mse_se is not none else '-' }}</td>
<td class="num">{{ '%.4g' % c.test_loss if c.test_loss is not none else '-' }}</td></tr>{% endfor %}
</table>
<p class="muted">success: the observed rate s/n; p̃ = (s+1)/(n+2); ± SE = sqrt(p̃(1−p̃)/n), the
smoothed SE the report's separation rule uses, never 0 (0/2 is not an exact 0 %); low n: fewer
than {{ low_n }} trials.</p>
{% else %}<p class="muted">no evaluated checkpoint yet</p>{% endif %}
"""

POLICY = """{% extends "base.html" %}
{% block title %}{{ p.kind }} {{ p.id[:12] }} · cotrainctl{% endblock %}
{% block main %}<h1>{{ p.kind }} <code>{{ p.id[:12] }}</code></h1>
<p class="desc">{{ p.label }}</p>
<p class="muted">sweeps: {% for s in p.sweeps %}<a href="/sweeps/{{ s | q }}">{{ s }}</a>{% if not loop.last %}, {% endif %}{% else %}none{% endfor %}
 · id <code>{{ p.id }}</code></p>
<div id="policy-live">{% include "policy_live.html" %}</div>
<h2>Evaluations</h2>
{% for e in p.evals %}<div class="card"><b>{{ e.kind }}</b> <a href="/policies/{{ e.id }}">{{ e.id[:12] }}</a>
 <span class="tag st-{{ e.state }}" style="color:#fff">{{ e.state }}</span> {{ e.label }}
{% if e.videos %}<div class="videos">{% for v in e.videos %}<figure>
{% if v.lower().endswith('.gif') %}<img class="video" loading="lazy" alt="{{ v }}" src="/artifacts/{{ e.id }}/{{ v | urlencode }}">
{% else %}<video class="video" controls preload="metadata" src="/artifacts/{{ e.id }}/{{ v | urlencode }}"></video>{% endif %}
<figcaption>{{ v }}</figcaption></figure>{% endfor %}</div>
{% elif e.state == 'succeeded' %}<p class="muted">no trial videos (the recipe's eval.video_trials, pixel policies only)</p>{% endif %}
</div>{% else %}<p class="muted">no evaluation of this task</p>{% endfor %}
<h2>Trials</h2>
{% if p.trials %}<table class="trials"><tr><th>evaluation</th><th>checkpoint</th><th>trial</th><th>success</th>
<th>failure</th><th>position error (m)</th><th>angle error (rad)</th><th>duration (s)</th></tr>
{% for t in p.trials %}<tr><td>{{ t.task_id[:12] }}</td><td>{{ t.checkpoint }}</td><td class="num">{{ t.trial }}</td>
<td class="{{ 'ok' if t.success else 'bad' }}">{{ 'yes' if t.success else 'no' }}</td><td>{{ t.failure_reason or '' }}</td>
<td class="num">{{ '%.4f' % t.position_error_m if t.position_error_m is not none else '' }}</td>
<td class="num">{{ '%.4f' % t.angle_error_rad if t.angle_error_rad is not none else '' }}</td>
<td class="num">{{ '%.1f' % t.duration_s if t.duration_s is not none else '' }}</td></tr>{% endfor %}
</table>{% if p.trials | length >= trials_shown %}<p class="muted">first {{ trials_shown }} trials shown</p>{% endif %}
{% else %}<p class="muted">no trials recorded yet</p>{% endif %}
<h2>Params</h2><pre class="log">{{ params_text }}</pre>
{% endblock %}
"""

COMPARE = """{% extends "base.html" %}
{% block title %}{{ name }} · compare · cotrainctl{% endblock %}
{% block main %}<h1>{{ name }}: curves of several policies</h1>
<p><a href="/sweeps/{{ name | q }}">cells</a> · <a href="/sweeps/{{ name | q }}/parallel">parallel coordinates</a>
 · <a href="/sweeps/{{ name | q }}/report">report</a></p>
<form method="get" action="/sweeps/{{ name | q }}/compare">
<p>metric <select name="metric">{% for key, label in metrics.items() %}<option value="{{ key }}"{% if key == metric %} selected{% endif %}>{{ label }}</option>{% endfor %}</select>
<button type="submit">draw</button>
{% if default %}<span class="muted">(nothing selected: the first row's policies)</span>{% endif %}
{% if left_out %}<span class="bad">{{ left_out }} more selected policies left out (at most {{ max_overlay }} curves)</span>{% endif %}</p>
<div class="card">{{ chart | safe }}
<p class="muted">The chart alone: <a href="/api/sweeps/{{ name | q }}/overlay.svg?{{ svg_query }}">overlay.svg</a>.
Reload to see new points.</p></div>
{% if curves %}<table class="overlay"><tr><th>policy</th><th class="text">cell</th><th>points</th><th>last value</th><th>success (best checkpoint)</th></tr>
{% for c in curves %}<tr><td><a href="/policies/{{ c.tile.policy_id }}">{{ c.tile.policy_id[:12] }}</a></td><td class="text">{{ c.label }}</td>
<td class="num">{{ c.points | length }}</td><td class="num">{{ '%.4g' % c.points[-1][1] if c.points else '-' }}</td>
<td class="num">{{ c.tile.rate.text if c.tile.n_trials else '-' }}{% if c.tile.rate.low_n %} <span class="lown">low n</span>{% endif %}</td></tr>{% endfor %}
</table>{% endif %}
<h2>Select policies</h2>
<div class="card pick"><table class="grid"><tr><th>cell</th>{% for a in grid.alphas %}<th>α={{ a }}</th>{% endfor %}</tr>
{% for row in grid.rows %}<tr><td>{{ row.label }}</td>{% for a in grid.alphas %}<td>
{% for i in row.columns.get(a, []) %}{% for t in grid.tiles[i] if t.policy_id %}<label><input type="checkbox" name="policy" value="{{ t.policy_id }}"{% if t.policy_id in selected %} checked{% endif %}>
 {{ t.role }} {{ t.policy_id[:6] }}{% if t.n_trials %} · {{ t.rate.counts }}{% endif %}</label>{% endfor %}{% endfor %}</td>{% endfor %}</tr>{% endfor %}
</table><p><button type="submit">draw the selected</button></p></div>
</form>
{% endblock %}
"""

PARALLEL = """{% extends "base.html" %}
{% block title %}{{ name }} · parallel coordinates · cotrainctl{% endblock %}
{% block main %}<h1>{{ name }}: cells in parallel coordinates</h1>
<p><a href="/sweeps/{{ name | q }}">cells</a> · <a href="/sweeps/{{ name | q }}/compare">compare curves</a>
 · <a href="/sweeps/{{ name | q }}/report">report</a>
{% if roles | length > 1 %} · policies: {% for r in roles %}{% if r == role %}<b>{{ r }}</b>{% else %}<a href="/sweeps/{{ name | q }}/parallel?role={{ r }}">{{ r }}</a>{% endif %} {% endfor %}{% endif %}</p>
<div class="card">{{ chart | safe }}
<p class="muted">One line per cell ({{ role }} policy): success is the observed rate s/n at the
evaluation's best checkpoint (the best so far while it runs); action MSE and test loss are the
training's offline metrics at that checkpoint's step (the last recorded values while nothing is
evaluated; n/a when not recorded there). A line links to its policy. The chart alone:
<a href="/api/sweeps/{{ name | q }}/parallel.svg?role={{ role }}">parallel.svg</a>, its numbers:
<a href="/api/sweeps/{{ name | q }}/parallel.json?role={{ role }}">parallel.json</a>.</p></div>
{% if cells %}<table class="cells"><tr><th>cell</th><th class="text">policy</th><th>|D_T|</th><th>|D_S|</th><th>α</th><th>seed</th>
<th class="text">strategy</th><th>s/n</th><th>success</th><th>± SE</th><th>checkpoint</th><th>action MSE</th><th>test loss</th></tr>
{% for c in cells %}{% set r = c.tile.rate %}<tr><td class="num">{{ c.cell }}</td><td class="text"><a href="/policies/{{ c.tile.policy_id }}">{{ c.tile.policy_id[:12] }}</a></td>
<td class="num">{{ c.coords.target_demos }}</td><td class="num">{{ c.coords.sim_demos }}</td>
<td class="num">{{ c.coords.alpha_text }}</td><td class="num">{{ c.coords.seed }}</td>
<td class="text">{{ c.coords.strategy or '-' }}</td>
<td class="num">{{ r.counts if c.tile.n_trials else '-' }}{% if r.low_n %} <span class="lown">low n</span>{% endif %}</td>
<td class="num">{{ percent(r.rate) if r.rate is not none else '-' }}</td><td class="num">{{ percent(r.se) if r.se is not none else '-' }}</td>
<td class="num">{{ c.tile.checkpoint or '-' }}</td>
<td class="num">{{ '%.4g' % c.metrics.action_mse if c.metrics.action_mse is not none else '-' }}</td>
<td class="num">{{ '%.4g' % c.metrics.test_loss if c.metrics.test_loss is not none else '-' }}</td></tr>{% endfor %}
</table>{% else %}<p class="muted">no cell with a {{ role }} policy</p>{% endif %}
{% endblock %}
"""

ERROR = """{% extends "base.html" %}
{% block main %}<h1>{{ status }}</h1><p>{{ message }}</p><p><a href="/">all sweeps</a></p>{% endblock %}
"""

TEMPLATES = {
    "base.html": BASE,
    "macros.html": MACROS,
    "index.html": INDEX,
    "sweeps_fragment.html": SWEEPS_FRAGMENT,
    "sweep.html": SWEEP,
    "sweep_summary.html": SWEEP_SUMMARY,
    "sweep_running.html": SWEEP_RUNNING,
    "sweep_failures.html": SWEEP_FAILURES,
    "policy.html": POLICY,
    "policy_live.html": POLICY_LIVE,
    "compare.html": COMPARE,
    "parallel.html": PARALLEL,
    "error.html": ERROR,
}


def environment() -> Environment:
    """The Jinja2 environment of the pages (autoescaping on for every template)."""
    return Environment(loader=DictLoader(TEMPLATES), autoescape=select_autoescape(default=True),
                       trim_blocks=True, lstrip_blocks=True)
