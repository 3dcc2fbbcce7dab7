// The mission page: sign in with a token, poll the API, draw the charts as plain SVG.
"use strict";
const state = { token: null, mission: null, info: null, sites: [], events: [], lastId: 0,
  explain: null, reportPage: 1, reportLog: null };
const $ = (id) => document.getElementById(id);
const SVG = "http://www.w3.org/2000/svg";
const COLORS = ["#1565c0", "#e65100", "#2e7d32", "#6a1b9a", "#c62828", "#00838f", "#5d4037",
  "#ad1457", "#9e9d24", "#455a64"];
const color = (k) => COLORS[k % COLORS.length];

async function api(path, options = {}) {
  const headers = Object.assign({ Authorization: "Bearer " + state.token }, options.headers || {});
  const r = await fetch(path, Object.assign({}, options, { headers }));
  const body = await r.json().catch(() => ({}));
  if (!r.ok) { throw new Error(body.detail || ("HTTP " + r.status)); }
  return body;
}

function el(tag, attrs, text) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

function fmt(x, digits = 3) { return x === null || x === undefined ? "–" : Number(x).toFixed(digits); }

function row(values, attrs = {}) {
  const tr = document.createElement("tr");
  Object.assign(tr.dataset, attrs.data || {});
  if (attrs.className) tr.className = attrs.className;
  for (const v of values) {
    const td = document.createElement("td"); td.textContent = v; tr.appendChild(td);
  }
  return tr;
}

// Tick values: about n round numbers covering [lo, hi].
function ticks(lo, hi, n = 5) {
  if (!(hi > lo)) { hi = lo + 1; }
  const raw = (hi - lo) / n, mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 2.5, 5, 10].map((s) => s * mag).find((s) => s >= raw);
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(+v.toFixed(10));
  return out;
}

// A plot frame: x and y scales from the ranges, axes with ticks and tick labels, axis titles.
// yTicks may be [[value, label], ...] (categorical axis) instead of numbers.
function frame(svg, opt) {
  svg.replaceChildren();
  const w = +svg.getAttribute("width"), h = +svg.getAttribute("height");
  const left = opt.left || 44, bottom = 36, top = 10, right = opt.right || 12;
  const [x0, x1] = opt.x, [y0, y1] = opt.y;
  const sx = (v) => left + (w - left - right) * (x1 === x0 ? 0.5 : (v - x0) / (x1 - x0));
  const sy = (v) => h - bottom - (h - bottom - top) * (y1 === y0 ? 0.5 : (v - y0) / (y1 - y0));
  svg.appendChild(el("line", { x1: left, y1: h - bottom, x2: w - right, y2: h - bottom,
    stroke: "#888", class: "axis" }));
  svg.appendChild(el("line", { x1: left, y1: top, x2: left, y2: h - bottom, stroke: "#888",
    class: "axis" }));
  const yt = opt.yTicks || ticks(Math.min(y0, y1), Math.max(y0, y1), 5).map((v) => [v, String(v)]);
  for (const [v, label] of yt) {
    svg.appendChild(el("line", { x1: left - 4, x2: left, y1: sy(v), y2: sy(v), stroke: "#888",
      class: "tick y-tick" }));
    svg.appendChild(el("text", { x: left - 6, y: sy(v) + 4, "text-anchor": "end",
      "font-size": 10, class: "tick-label y-tick-label" }, label));
  }
  if (opt.xTicks !== false) {
    const xt = opt.xTicks || ticks(x0, x1, 5).filter((v) => Number.isInteger(v) || !opt.integer)
      .map((v) => [v, String(v)]);
    for (const [v, label] of xt) {
      svg.appendChild(el("line", { x1: sx(v), x2: sx(v), y1: h - bottom, y2: h - bottom + 4,
        stroke: "#888", class: "tick x-tick" }));
      svg.appendChild(el("text", { x: sx(v), y: h - bottom + 15, "text-anchor": "middle",
        "font-size": 10, class: "tick-label x-tick-label" }, label));
    }
  }
  if (opt.xTitle) svg.appendChild(el("text", { x: (left + w - right) / 2, y: h - 4,
    "text-anchor": "middle", "font-size": 11, class: "axis-title" }, opt.xTitle));
  if (opt.yTitle) svg.appendChild(el("text", { x: 10, y: top + (h - bottom - top) / 2,
    "text-anchor": "middle", "font-size": 11, class: "axis-title",
    transform: `rotate(-90 10 ${top + (h - bottom - top) / 2})` }, opt.yTitle));
  return { sx, sy, w, h, left, bottom, top, right };
}

function renderSites() {
  const body = $("sites").querySelector("tbody");
  body.replaceChildren();
  const stale = state.explain && state.explain.score_stale;
  for (const s of state.sites) {
    const tr = row([s.site, s.name, s.visits, s.reports, fmt(s.psi_mean),
      "[" + fmt(s.psi_low) + ", " + fmt(s.psi_high) + "]", fmt(s.score) + (stale ? " (stale)" : "")],
      { className: s.chosen ? "chosen" : "" });
    if (stale) tr.lastChild.className = "stale";
    body.appendChild(tr);
  }
  const note = $("score-stale");
  if (stale) {
    const since = state.explain.n_events - state.explain.last_decision;
    note.textContent = "Stale: " + since + " event(s) since the last decision (event " +
      state.explain.last_decision + "); see 'Why this site' for the scores recomputed now.";
  }
  note.hidden = !stale;
}

function renderWhy() {
  const ex = state.explain;
  const body = $("explain").querySelector("tbody");
  body.replaceChildren();
  const hasTerms = ex.sites.length && ex.sites[0].efe !== null;
  $("why-section").hidden = !hasTerms;
  if (!hasTerms) return;
  const efe = ex.sites.map((s) => s.efe);
  const best = efe.indexOf(Math.min(...efe));
  $("why-note").textContent = "Expected free energy of visiting each site now, recomputed for " +
    "the state after event " + ex.terms_of_event + ": risk (how far the predicted labels are " +
    "from the preference) plus ambiguity (the expected uncertainty of a reading, lowered by " +
    "what it would teach). Lowest EFE: " + ex.sites[best].name + ".";
  ex.sites.forEach((s, k) => body.appendChild(row([s.site, s.name, fmt(s.risk, 4),
    fmt(s.ambiguity, 4), fmt(s.efe, 4)], { className: k === best ? "chosen" : "",
    data: { site: s.site } })));
  const svg = $("efe-chart");
  const vals = ex.sites.flatMap((s) => [s.risk, s.ambiguity, s.efe, 0]);
  const lo = Math.min(...vals), hi = Math.max(...vals), pad = 0.05 * (hi - lo || 1);
  const K = ex.sites.length;
  const f = frame(svg, { x: [0, K], y: [lo - pad, hi + pad], xTicks: false,
    yTitle: "nats", right: 84 });
  svg.appendChild(el("line", { x1: f.left, x2: f.w - f.right, y1: f.sy(0), y2: f.sy(0),
    stroke: "#bbb", "stroke-dasharray": "3 3" }));
  const bw = (f.sx(1) - f.sx(0)) / 3;
  ex.sites.forEach((s, k) => {
    [["risk", s.risk, "#1565c0"], ["ambiguity", s.ambiguity, "#ef6c00"]].forEach(([name, v, c], j) => {
      const x = f.sx(k) + bw * (0.5 + j), y = Math.min(f.sy(v), f.sy(0));
      svg.appendChild(el("rect", { x, y, width: bw * 0.9, height: Math.abs(f.sy(v) - f.sy(0)),
        fill: c, class: "bar " + name, "data-site": k, "data-value": v }));
    });
    svg.appendChild(el("circle", { cx: f.sx(k) + bw * 1.45, cy: f.sy(s.efe), r: 4,
      fill: k === best ? "#c62828" : "#222", class: "efe-mark", "data-site": k }));
    svg.appendChild(el("text", { x: f.sx(k + 0.5), y: f.h - f.bottom + 15, "text-anchor": "middle",
      "font-size": 10, class: "tick-label x-tick-label" }, s.name));
  });
  const legend = [["risk", "#1565c0"], ["ambiguity", "#ef6c00"], ["EFE", "#222"]];
  legend.forEach(([name, c], j) => {
    svg.appendChild(el("rect", { x: f.w - 76, y: 12 + 14 * j, width: 10, height: 10, fill: c }));
    svg.appendChild(el("text", { x: f.w - 62, y: 21 + 14 * j, "font-size": 10 }, name));
  });
}

function renderPredicted() {
  const ex = state.explain;
  const head = $("predicted").querySelector("thead tr");
  head.replaceChildren(...["#", "site", ...ex.labels.map((l, f) => "p(" + l + ")" +
    (f === ex.preferred_label ? " = ψ" : "")), "distribution"].map((t) => {
    const th = document.createElement("th"); th.textContent = t; return th; }));
  const body = $("predicted").querySelector("tbody");
  body.replaceChildren();
  for (const s of ex.sites) {
    const tr = row([s.site, s.name, ...s.predicted.map((p) => fmt(p))], { data: { site: s.site } });
    const td = document.createElement("td");
    const svg = el("svg", { width: 120, height: 12, class: "dist" });
    let x = 0;
    s.predicted.forEach((p, f) => {
      svg.appendChild(el("rect", { x, y: 0, width: 120 * p, height: 12, fill: color(f) }));
      x += 120 * p;
    });
    td.appendChild(svg); tr.appendChild(td);
    body.appendChild(tr);
  }
}

function renderDecisions() {
  const svg = $("decisions-chart");
  const K = state.info.sites.length;
  const dec = state.events.filter((e) => e.kind === "decision");
  const T = Math.max(1, dec.length ? dec[dec.length - 1].step : 1);
  const f = frame(svg, { x: [1, Math.max(T, 2)], y: [K - 1, 0], left: 70, integer: true,
    yTicks: state.info.sites.map((n, k) => [k, n]), xTitle: "step" });
  for (const d of dec) {
    svg.appendChild(el("circle", { cx: f.sx(d.step), cy: f.sy(d.site), r: 3, fill: color(d.site) }));
  }
}

function renderPsi() {
  const svg = $("psi-chart");
  const K = state.sites.length;
  const f = frame(svg, { x: [0, K], y: [0, 1], xTicks: false, yTitle: "ψ" });
  state.sites.forEach((s, k) => {
    const cx = f.sx(k + 0.5);
    svg.appendChild(el("line", { x1: cx, x2: cx, y1: f.sy(s.psi_low), y2: f.sy(s.psi_high),
      stroke: "#888", "stroke-width": 2 }));
    svg.appendChild(el("circle", { cx, cy: f.sy(s.psi_mean), r: 4,
      fill: s.chosen ? "#e65100" : "#1565c0" }));
    svg.appendChild(el("text", { x: cx, y: f.h - f.bottom + 15, "text-anchor": "middle",
      "font-size": 10, class: "tick-label x-tick-label" }, s.name));
  });
}

function renderPsiHistory() {
  const svg = $("psi-history-chart");
  const hist = state.explain.history;
  const T = hist.steps.length ? hist.steps[hist.steps.length - 1] : 1;
  const f = frame(svg, { x: [1, Math.max(T, 2)], y: [0, 1], integer: true, xTitle: "step",
    yTitle: "ψ", right: 64 });
  state.explain.sites.forEach((s, k) => {
    const pts = hist.steps.map((t, i) => f.sx(t) + "," + f.sy(hist.psi_mean[i][k]));
    if (!pts.length) return;
    svg.appendChild(el("polyline", { points: pts.join(" "), fill: "none", stroke: color(k),
      "stroke-width": 1.5, class: "psi-line", "data-site": k }));
    svg.appendChild(el("text", { x: f.w - f.right + 6, y: 14 + 12 * k, "font-size": 10,
      fill: color(k) }, s.name));
  });
}

function reporterName(user, simulated) { return simulated ? user + " (simulated)" : user; }

function renderReporters() {
  const body = $("reporters").querySelector("tbody");
  body.replaceChildren();
  const fp0 = state.info.fp_rate;
  for (const r of state.explain.reporters) {
    const model = r.model === "assumed" ? "assumed (fusion FP)" : r.model;
    body.appendChild(row([r.user, r.simulated ? "simulated" : "human", model,
      fmt(r.fp === null ? fp0 : r.fp), r.reports], { data: { user: r.user } }));
  }
}

function renderReports() {
  const body = $("reports").querySelector("tbody");
  body.replaceChildren();
  const log = state.reportLog;
  for (const e of log.reports) {
    const label = (e.negative ? "not " : "") + state.info.labels[e.label];
    body.appendChild(row([e.event_id, e.time.replace("T", " ").slice(0, 19),
      reporterName(e.user, e.simulated), state.info.sites[e.site], label, fmt(e.gamma1),
      fmt(e.fp_assumed)], { data: { eventId: e.event_id } }));
  }
  $("reports-page").textContent = "page " + log.page + " of " + log.pages + " · " + log.total +
    " reports";
  $("reports-prev").disabled = log.page <= 1;
  $("reports-next").disabled = log.page >= log.pages;
}

async function loadReports() {
  const base = "/api/missions/" + encodeURIComponent(state.mission);
  state.reportLog = await api(base + "/reports?per_page=10&page=" + state.reportPage);
  state.reportPage = state.reportLog.page;
  renderReports();
}

async function refresh() {
  try {
    const base = "/api/missions/" + encodeURIComponent(state.mission);
    state.info = await api(base);
    state.sites = await api(base + "/sites");
    state.explain = await api(base + "/explain");
    const fresh = await api(base + "/events?after=" + state.lastId);
    state.events = state.events.concat(fresh);
    if (state.events.length) state.lastId = state.events[state.events.length - 1].event_id;
    $("step").textContent = state.info.step;
    $("n-events").textContent = state.info.n_events;
    $("policy").textContent = state.info.policy;
    $("fusion").textContent = state.info.fusion + " (FP " + state.info.fp_rate + ")";
    $("belief").textContent = Object.entries(state.info.belief)
      .filter(([, v]) => v !== null).map(([k, v]) => k + " " + v).join(", ");
    $("preferred").textContent = state.info.labels[state.info.preferred_label];
    $("updated").textContent = new Date().toISOString().slice(11, 19);
    renderSites(); renderWhy(); renderPredicted(); renderDecisions(); renderPsi();
    renderPsiHistory(); renderReporters();
    await loadReports();
    $("status").classList.remove("error");
  } catch (err) {
    $("status").classList.add("error");
    $("updated").textContent = "error: " + err.message;
  }
}

function fillSelect(sel, names) {
  sel.replaceChildren(...names.map((n, i) => { const o = document.createElement("option");
    o.value = i; o.textContent = n; return o; }));
}

async function signIn(token) {
  state.token = token;
  try {
    const me = await api("/api/whoami");
    state.mission = me.mission;
    $("whoami").textContent = me.user + " (" + me.role + ")";
    $("mission-name").textContent = me.mission;
    sessionStorage.setItem("oacmab-token", token);
    $("signin").hidden = true; $("main").hidden = false;
    $("report-section").hidden = me.role !== "scientist";
    await refresh();
    fillSelect($("report-site"), state.info.sites);
    fillSelect($("report-label"), state.info.labels);
    setInterval(refresh, 2000);
  } catch (err) {
    $("signin-error").textContent = "sign-in failed: " + err.message;
  }
}

$("signin-form").addEventListener("submit", (ev) => { ev.preventDefault(); signIn($("token").value.trim()); });

$("reports-prev").addEventListener("click", () => { state.reportPage -= 1; loadReports(); });
$("reports-next").addEventListener("click", () => { state.reportPage += 1; loadReports(); });

$("report-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const negative = document.querySelector("input[name=polarity]:checked").value === "negative";
  const body = { site: +$("report-site").value, label: +$("report-label").value, negative };
  const out = $("report-result");
  try {
    const r = await api("/api/missions/" + encodeURIComponent(state.mission) + "/reports", {
      method: "POST", body: JSON.stringify(body),
      headers: { "Content-Type": "application/json", "Idempotency-Key": crypto.randomUUID() } });
    out.className = "ok";
    out.textContent = "report " + r.event_id + " fused; γ₁ = " + fmt(r.gamma1);
    await refresh();
  } catch (err) { out.className = "error"; out.textContent = "not sent: " + err.message; }
});

const saved = sessionStorage.getItem("oacmab-token");
if (saved) signIn(saved);
