// The mission page: sign in with a token, poll the API, draw the charts as plain SVG.
"use strict";
const state = { token: null, mission: null, info: null, sites: [], events: [], lastId: 0 };
const $ = (id) => document.getElementById(id);
const SVG = "http://www.w3.org/2000/svg";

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

function renderSites() {
  const body = $("sites").querySelector("tbody");
  body.replaceChildren();
  for (const s of state.sites) {
    const tr = document.createElement("tr");
    if (s.chosen) tr.className = "chosen";
    for (const v of [s.site, s.name, s.visits, s.reports, fmt(s.psi_mean),
                     "[" + fmt(s.psi_low) + ", " + fmt(s.psi_high) + "]", fmt(s.score)]) {
      const td = document.createElement("td"); td.textContent = v; tr.appendChild(td);
    }
    body.appendChild(tr);
  }
}

function axes(svg, w, h, m, yLabels, xMax) {
  svg.appendChild(el("line", { x1: m, y1: h - m, x2: w - 10, y2: h - m, stroke: "#888" }));
  svg.appendChild(el("line", { x1: m, y1: 10, x2: m, y2: h - m, stroke: "#888" }));
  yLabels.forEach(([y, t]) => svg.appendChild(el("text", { x: m - 6, y: y + 4, "text-anchor": "end",
    "font-size": 11 }, t)));
  if (xMax !== undefined) svg.appendChild(el("text", { x: w - 12, y: h - m + 16,
    "text-anchor": "end", "font-size": 11 }, "step " + xMax));
}

function renderDecisions() {
  const svg = $("decisions-chart"); svg.replaceChildren();
  const w = +svg.getAttribute("width"), h = +svg.getAttribute("height"), m = 70;
  const K = state.info.sites.length;
  const dec = state.events.filter((e) => e.kind === "decision");
  const T = Math.max(1, dec.length ? dec[dec.length - 1].step : 1);
  const y = (k) => 10 + (h - m - 20) * (K === 1 ? 0.5 : k / (K - 1));
  axes(svg, w, h, m, state.info.sites.map((n, k) => [y(k), n]), T);
  for (const d of dec) {
    const x = m + (w - m - 20) * (T === 1 ? 0.5 : (d.step - 1) / (T - 1));
    svg.appendChild(el("circle", { cx: x, cy: y(d.site), r: 3, fill: "#1565c0" }));
  }
}

function renderPsi() {
  const svg = $("psi-chart"); svg.replaceChildren();
  const w = +svg.getAttribute("width"), h = +svg.getAttribute("height"), m = 40;
  const K = state.sites.length;
  const y = (p) => h - m - (h - m - 10) * p;
  axes(svg, w, h, m, [[y(0), "0"], [y(0.5), "0.5"], [y(1), "1"]]);
  const bw = (w - m - 20) / Math.max(K, 1);
  state.sites.forEach((s, k) => {
    const cx = m + bw * (k + 0.5);
    svg.appendChild(el("line", { x1: cx, x2: cx, y1: y(s.psi_low), y2: y(s.psi_high),
      stroke: "#888", "stroke-width": 2 }));
    svg.appendChild(el("circle", { cx, cy: y(s.psi_mean), r: 4,
      fill: s.chosen ? "#e65100" : "#1565c0" }));
    svg.appendChild(el("text", { x: cx, y: h - m + 14, "text-anchor": "middle", "font-size": 10 },
      s.name));
  });
}

function renderReports() {
  const body = $("reports").querySelector("tbody");
  body.replaceChildren();
  const reps = state.events.filter((e) => e.kind === "report").slice(-50).reverse();
  for (const e of reps) {
    const tr = document.createElement("tr");
    tr.dataset.eventId = e.event_id;
    for (const v of [e.event_id, e.time.replace("T", " ").slice(0, 19), e.user,
                     state.info.sites[e.site], state.info.labels[e.label], fmt(e.gamma1)]) {
      const td = document.createElement("td"); td.textContent = v; tr.appendChild(td);
    }
    body.appendChild(tr);
  }
}

async function refresh() {
  try {
    const base = "/api/missions/" + encodeURIComponent(state.mission);
    state.info = await api(base);
    state.sites = await api(base + "/sites");
    const fresh = await api(base + "/events?after=" + state.lastId);
    state.events = state.events.concat(fresh);
    if (state.events.length) state.lastId = state.events[state.events.length - 1].event_id;
    $("step").textContent = state.info.step;
    $("n-events").textContent = state.info.n_events;
    $("policy").textContent = state.info.policy;
    $("fusion").textContent = state.info.fusion + " (FP " + state.info.fp_rate + ")";
    $("preferred").textContent = state.info.labels[state.info.preferred_label];
    $("updated").textContent = new Date().toISOString().slice(11, 19);
    renderSites(); renderDecisions(); renderPsi(); renderReports();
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
