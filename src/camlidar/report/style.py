"""The report page's style sheet: one inline ``<style>`` block (no external font or file).

Colours match :mod:`camlidar.report.plots` (initial grey, final blue); the overlay layout
switch (side by side, stacked, blink) is pure CSS on radio buttons, so the page needs no script.
"""

CSS = """
:root { --bad:#c0392b; --bad-bg:#fdecea; --warn:#b7791f; --warn-bg:#fff6e0; --info:#2b6cb0; --info-bg:#ebf4ff;
  --ok:#2f855a; --ok-bg:#e6f6ec; --fg:#1f2933; --muted:#66788a; --line:#d9e0e7; --final:#1f6fb4; --initial:#8c8c8c; }
* { box-sizing: border-box; }
body { margin:0; font-family: -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, "DejaVu Sans", sans-serif;
  color:var(--fg); background:#f4f6f8; font-size:14px; line-height:1.45; }
main { max-width:1360px; margin:0 auto; padding:0 20px 40px; }
nav { position:sticky; top:0; z-index:5; background:#1f2933; color:#fff; padding:8px 20px; font-size:13px; }
nav a { color:#cfe3f7; text-decoration:none; margin-right:18px; }
nav b { margin-right:24px; }
header { background:#fff; border:1px solid var(--line); border-radius:8px; padding:18px 22px; margin-top:16px; }
h1 { margin:0; font-size:22px; }
.subtitle { color:var(--muted); margin-top:2px; }
.verdict { margin:14px 0 12px; padding:10px 14px; border-radius:6px; font-weight:600; font-size:15px;
  border-left:6px solid; }
.verdict.ok { background:var(--ok-bg); border-color:var(--ok); color:#22543d; }
.verdict.warn { background:var(--warn-bg); border-color:var(--warn); color:#7b4f0f; }
.verdict.bad { background:var(--bad-bg); border-color:var(--bad); color:#8b1e14; }
.verdict .count { font-weight:400; }
.cards { display:grid; grid-template-columns:repeat(4, minmax(0, 1fr)); gap:10px; }
.cards-title { font-size:12px; font-weight:600; color:var(--muted); letter-spacing:.02em;
  margin:12px 0 5px; }
table.mini th, table.mini td { border:none; padding:1px 8px 1px 0; background:none; font-size:13.5px; }
table.mini th { font-weight:600; color:var(--fg); text-align:left; width:34px; }
table.mini td { text-align:right; } table.mini td.pm { text-align:left; color:var(--muted); }
.card .value + table.mini { margin-top:2px; }
.card { border:1px solid var(--line); border-radius:6px; padding:8px 12px; background:#fbfcfd; }
.card .label { color:var(--muted); font-size:12px; }
.card .value { font-size:16px; font-weight:600; font-variant-numeric:tabular-nums; }
.card .sub { color:var(--muted); font-size:12px; font-variant-numeric:tabular-nums; }
.pm { color:var(--muted); font-weight:400; }
.unit { color:var(--muted); font-weight:400; font-size:11px; }
.warnings { margin:0 0 4px; display:flex; flex-direction:column; gap:6px; }
.w { padding:9px 12px; border-radius:6px; border-left:6px solid; background:#fff; }
.w .tag { display:inline-block; min-width:78px; font-weight:700; font-size:11px; letter-spacing:.04em; }
.w.error { background:var(--bad-bg); border-color:var(--bad); } .w.error .tag { color:var(--bad); }
.w.warning { background:var(--warn-bg); border-color:var(--warn); } .w.warning .tag { color:var(--warn); }
.w.info { background:var(--info-bg); border-color:var(--info); } .w.info .tag { color:var(--info); }
.w.ok { background:var(--ok-bg); border-color:var(--ok); } .w.ok .tag { color:var(--ok); }
section { background:#fff; border:1px solid var(--line); border-radius:8px; padding:14px 22px 18px; margin-top:16px; }
h2 { font-size:17px; margin:0 0 6px; }
.note { color:var(--muted); margin:0 0 10px; font-size:13px; }
.muted { color:var(--muted); }
.overlay-row { display:grid; grid-template-columns:1fr 1fr; gap:12px; margin-bottom:12px; }
#overlays input[type=radio] { position:absolute; opacity:0; pointer-events:none; }
.toolbar { display:flex; justify-content:space-between; align-items:flex-start; flex-wrap:wrap; gap:10px; }
.switch { font-size:12px; color:var(--muted); }
.switch label { display:inline-block; margin-left:6px; padding:2px 10px; border:1px solid var(--line);
  border-radius:12px; cursor:pointer; color:var(--fg); background:#fff; }
#ov-side:checked ~ .toolbar label[for=ov-side], #ov-stack:checked ~ .toolbar label[for=ov-stack],
#ov-blink:checked ~ .toolbar label[for=ov-blink] { background:var(--final); border-color:var(--final); color:#fff; }
#ov-stack:checked ~ .overlay-rows .overlay-row, #ov-blink:checked ~ .overlay-rows .overlay-row {
  grid-template-columns:1fr; }
#ov-blink:checked ~ .overlay-rows figure { grid-area:1 / 1; }
#ov-blink:checked ~ .overlay-rows figure.initial { z-index:1; opacity:0; background:#fff; }
#ov-blink:checked ~ .overlay-rows .overlay-row:hover figure.initial { opacity:1; }
figure { margin:0; }
figure img { width:100%; height:auto; display:block; border-radius:4px; border:1px solid var(--line); }
figcaption { font-size:12px; margin-bottom:3px; }
.badge { display:inline-block; padding:0 7px; border-radius:9px; color:#fff; font-size:11px; font-weight:600; }
.badge.initial { background:var(--initial); } .badge.final { background:var(--final); }
.legend { display:flex; align-items:flex-start; gap:8px; font-size:12px; color:var(--muted); margin-bottom:10px; }
.legend .bar { width:360px; } .legend .bar img { width:360px; height:14px; display:block; border-radius:2px; }
.legend .ticks { display:flex; justify-content:space-between; }
.plot img { max-width:100%; height:auto; display:block; margin:0 auto; }
.plot-row { display:grid; grid-template-columns:2fr 3fr; gap:16px; align-items:start; }
.plot-row .plot img { width:100%; }
table { border-collapse:collapse; font-variant-numeric:tabular-nums; }
table.iters { width:100%; }
table.iters th, table.iters td { padding:4px 6px; }
table.iters td:nth-child(12) { white-space:normal; text-align:left; min-width:11em; }
table.iters th:nth-child(12) { text-align:left; }
div.scroll { overflow-x:auto; }
table.params td, table.params th { padding:4px 16px; }
th, td { padding:4px 10px; border-bottom:1px solid var(--line); text-align:right; white-space:nowrap; }
th { background:#f0f3f6; font-weight:600; font-size:12px; }
td:first-child, th:first-child { text-align:left; }
table.iters td:nth-child(2), table.iters td:nth-child(3), table.iters th:nth-child(2),
table.iters th:nth-child(3) { text-align:left; }
tr.group-row td { background:#fafbfc; text-align:left; padding-top:8px; }
.group { font-weight:600; color:var(--muted); font-size:12px; }
.joint { font-size:12px; color:var(--fg); }
tr.poor td { background:var(--warn-bg); }
table.narrow { min-width:380px; }
table.kv th { text-align:left; vertical-align:top; width:190px; background:none; border-bottom:1px solid var(--line); }
table.kv td { text-align:left; white-space:normal; }
table.kv.inner th, table.kv.inner td { border:none; padding:1px 12px 1px 0; font-size:13px; width:auto; }
code, pre { font-family: "SFMono-Regular", Consolas, "DejaVu Sans Mono", monospace; font-size:12.5px; }
code { background:#f0f3f6; padding:1px 5px; border-radius:3px; white-space:pre-wrap; word-break:break-all; }
details { margin-top:12px; } summary { cursor:pointer; font-weight:600; }
pre { background:#f6f8fa; border:1px solid var(--line); border-radius:6px; padding:10px; overflow-x:auto; }
footer { color:var(--muted); font-size:12px; text-align:center; margin-top:18px; }
@media (max-width: 900px) { .overlay-row, .plot-row, .cards { grid-template-columns:1fr; } }
"""
