// ttbi dashboard: plain JavaScript over the JSON API (/api/v1). The API token, when the server needs one, is
// entered once and kept in sessionStorage; every request sends it as a bearer token (never in a URL).
"use strict";

const API = "/api/v1";
const TOKEN_KEY = "ttbi-token";
const TERMINAL = ["succeeded", "failed", "cancelled"];

function authHeaders(extra = {}) {
  const token = sessionStorage.getItem(TOKEN_KEY);
  return token ? { ...extra, Authorization: `Bearer ${token}` } : extra;
}

class ApiError extends Error {}

async function api(path, options = {}) {
  const response = await fetch(API + path, { ...options, headers: authHeaders(options.headers || {}) });
  if (response.status === 401) {
    showLogin();
    throw new ApiError("this server needs an API token");
  }
  return response;
}

async function getJson(path, options) {
  const response = await api(path, options);
  const body = await response.json();
  if (!response.ok) throw new ApiError(body.detail || response.statusText);
  return body;
}

// A figure or a CSV file: fetched with the token, handed to the page as an object URL.
async function blobUrl(path) {
  const response = await api(path);
  if (!response.ok) {
    const body = await response.json().catch(() => ({}));
    throw new ApiError(body.detail || response.statusText);
  }
  return URL.createObjectURL(await response.blob());
}

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "class") node.className = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else if (value !== undefined && value !== null) node.setAttribute(key, value);
  }
  for (const child of children.flat()) {
    if (child !== null && child !== undefined) node.append(child instanceof Node ? child : String(child));
  }
  return node;
}

function say(text, isError = false) {
  const box = document.getElementById("message");
  if (!box) return;
  box.textContent = text;
  box.className = isError ? "error" : "muted";
}

function showLogin() {
  const box = document.getElementById("login");
  if (!box || box.childElementCount) return;
  const input = el("input", { id: "token", type: "password", autocomplete: "off", required: "" });
  box.append(
    el("h2", {}, "API token"),
    el("p", {}, "This server requires a token. It is kept in this browser tab only (session storage)."),
    el("form", {
      onsubmit: (event) => {
        event.preventDefault();
        sessionStorage.setItem(TOKEN_KEY, input.value.trim());
        location.reload();
      },
    }, el("label", { for: "token" }, "Token", input), el("button", { type: "submit" }, "Use token")),
  );
  box.hidden = false;
  input.focus();
}

function when(value) {
  return value ? new Date(value).toLocaleString() : "–";
}

function eta(seconds) {
  if (seconds === null || seconds === undefined) return "–";
  if (seconds < 90) return `${Math.round(seconds)} s`;
  if (seconds < 5400) return `${Math.round(seconds / 60)} min`;
  return `${(seconds / 3600).toFixed(1)} h`;
}

function countsText(counts) {
  return Object.entries(counts).filter(([, n]) => n).map(([state, n]) => `${state} ${n}`).join(", ") || "no cases";
}

function progressCell(summary) {
  const percent = Math.round(100 * summary.progress);
  return el("span", {},
    el("progress", { max: "100", value: String(percent), "aria-label": `progress ${percent} %` }), ` ${percent} %`,
    el("div", { class: "counts" }, countsText(summary.counts)));
}

function number(value) {
  if (value === null || value === undefined) return "–";
  return Math.abs(value) >= 1e4 || (Math.abs(value) < 1e-2 && value !== 0) ? value.toExponential(3) : value.toFixed(3);
}

// Server-Sent Events over fetch (EventSource cannot send the token). Reconnects with Last-Event-ID after a drop.
async function followEvents(studyId, onEvent) {
  let lastId = null;
  for (;;) {
    try {
      const headers = lastId ? { "Last-Event-ID": lastId } : {};
      const response = await api(`/studies/${studyId}/events`, { headers });
      if (!response.ok) throw new ApiError(`events: ${response.status}`);
      const reader = response.body.getReader();
      const decoder = new TextDecoder();
      let buffer = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buffer += decoder.decode(value, { stream: true });
        let split;
        while ((split = buffer.search(/\r?\n\r?\n/)) >= 0) {
          const block = buffer.slice(0, split);
          buffer = buffer.slice(split).replace(/^\r?\n\r?\n/, "");
          let kind = "message", data = "", id = null;
          for (const line of block.split(/\r?\n/)) {
            if (line.startsWith("event:")) kind = line.slice(6).trim();
            else if (line.startsWith("data:")) data += line.slice(5).trim();
            else if (line.startsWith("id:")) id = line.slice(3).trim();
          }
          if (id) lastId = id;
          if (data) Promise.resolve(onEvent(kind, JSON.parse(data))).catch((error) => say(error.message, true));
          if (kind === "end") return;
        }
      }
    } catch (error) {
      if (error instanceof ApiError && error.message.includes("token")) return;
    }
    say("connection lost, reconnecting…");
    await new Promise((resolve) => setTimeout(resolve, 1000));
  }
}

// ---------------------------------------------------------------- studies list
async function studiesPage() {
  const form = document.getElementById("filters");
  const params = new URLSearchParams(location.search);
  form.state.value = params.get("state") || "";
  form.name.value = params.get("name") || "";
  const query = new URLSearchParams({ limit: "20" });
  for (const key of ["state", "name", "cursor"]) if (params.get(key)) query.set(key, params.get(key));
  const body = await getJson(`/studies?${query}`);
  const rows = document.getElementById("studies");
  rows.replaceChildren(...body.items.map((s) => el("tr", {},
    el("td", {}, el("a", { href: `/studies/${s.id}` }, s.name)),
    el("td", { class: "wide" }, s.owner || "–"),
    el("td", { class: `state ${s.state}` }, s.state),
    el("td", {}, progressCell(s)),
    el("td", { class: "wide" }, when(s.started_at)),
    el("td", {}, TERMINAL.includes(s.state) ? "–" : eta(s.eta_seconds)))));
  if (!body.items.length) rows.append(el("tr", {}, el("td", { colspan: "6" }, "No studies.")));
  const next = document.getElementById("next");
  next.hidden = !body.next_cursor;
  if (body.next_cursor) {
    const nextParams = new URLSearchParams(params);
    nextParams.set("cursor", body.next_cursor);
    next.href = `?${nextParams}`;
  }
  say(`${body.items.length} studies shown, newest first.`);
  if (body.items.some((s) => !TERMINAL.includes(s.state))) setTimeout(() => studiesPage().catch(() => {}), 3000);
}

// ---------------------------------------------------------------- one study
const sortState = { key: "amplification", descending: true };

async function studyPage(studyId) {
  const metricSelect = document.getElementById("metric");
  let summary = await getJson(`/studies/${studyId}`);
  const started = Date.now();
  const startDone = summary.counts.succeeded + summary.counts.failed;

  function renderSummary(s) {
    document.getElementById("name").textContent = s.name;
    const state = document.getElementById("state");
    state.textContent = s.state;
    state.className = `state ${s.state}`;
    document.getElementById("progress").replaceChildren(progressCell(s));
    document.getElementById("times").textContent =
      `started ${when(s.started_at)} · finished ${when(s.finished_at)} · ETA ${TERMINAL.includes(s.state) ? "–" : eta(s.eta_seconds)}`;
    const done = s.counts.succeeded + s.counts.failed - startDone;
    const minutes = (Date.now() - started) / 60000;
    document.getElementById("throughput").textContent =
      done > 0 && minutes > 0 ? `${(done / minutes).toFixed(1)} cases/min computed while this page is open` : "";
    document.getElementById("cancel").disabled = TERMINAL.includes(s.state);
    document.getElementById("retry").disabled = !s.counts.failed;
  }

  async function renderFailed() {
    const body = await getJson(`/studies/${studyId}/cases?state=failed&limit=200`);
    const rows = document.getElementById("failed");
    rows.replaceChildren(...body.items.map((c) => el("tr", {},
      el("td", {}, el("a", { href: `/cases/${c.id}` }, c.id.slice(0, 8))),
      el("td", { class: "num" }, c.speed), el("td", {}, c.defect), el("td", { class: "error" }, c.error || ""))));
    document.getElementById("failed-section").hidden = !body.items.length;
  }

  async function renderMetrics() {
    const done = await getJson(`/studies/${studyId}/cases?state=succeeded,reused&limit=1`);
    if (!done.items.length || metricSelect.options.length) return;
    const detail = await getJson(`/cases/${done.items[0].id}`);
    const names = Object.keys(detail.peaks).sort();
    const preferred = "rail_acceleration_vertical_left_A";
    metricSelect.replaceChildren(...names.map((n) => el("option", { value: n }, n)));
    metricSelect.value = names.includes(preferred) ? preferred : names[0];
  }

  let rows = [];
  function renderTable() {
    const key = sortState.key;
    const value = (r) => (key === "speed" ? r.speed : key === "defect" ? r.defect : r[key]);
    rows.sort((a, b) => {
      const x = value(a), y = value(b);
      const order = typeof x === "string" ? x.localeCompare(y) : (x ?? -Infinity) - (y ?? -Infinity);
      return sortState.descending ? -order : order;
    });
    document.getElementById("amplification").replaceChildren(...rows.map((r) => el("tr", {},
      el("td", { class: "num" }, r.speed), el("td", {}, el("a", { href: `/cases/${r.case_id}` }, r.defect)),
      el("td", { class: "num" }, number(r.peak)), el("td", { class: "num" }, number(r.baseline_peak)),
      el("td", { class: "num" }, r.amplification === null ? "–" : r.amplification.toFixed(3)))));
    for (const header of document.querySelectorAll("th[data-key]")) {
      const active = header.dataset.key === key;
      header.setAttribute("aria-sort", active ? (sortState.descending ? "descending" : "ascending") : "none");
    }
  }

  async function renderResults() {
    await renderMetrics();
    const metric = metricSelect.value;
    if (!metric) return;
    const body = await getJson(`/studies/${studyId}/amplification?metric=${encodeURIComponent(metric)}`);
    rows = body.items;
    renderTable();
    document.getElementById("results-section").hidden = false;
    for (const [id, kind] of [["fig-heatmap", "heatmap"], ["fig-speed", "speed"], ["fig-sleepers", "sleepers"]]) {
      const img = document.getElementById(id);
      try {
        img.src = await blobUrl(`/studies/${studyId}/plots/${kind}?metric=${encodeURIComponent(metric)}`);
        img.alt = `${kind} plot of ${metric}`;
        img.parentElement.hidden = false;
      } catch (error) {
        img.parentElement.hidden = true;
      }
    }
  }

  for (const header of document.querySelectorAll("th[data-key] button")) {
    header.addEventListener("click", () => {
      const key = header.parentElement.dataset.key;
      sortState.descending = sortState.key === key ? !sortState.descending : true;
      sortState.key = key;
      renderTable();
    });
  }
  const guarded = (handler) => () => handler().catch((error) => say(error.message, true));
  document.getElementById("csv").addEventListener("click", guarded(async () => {
    const metric = metricSelect.value;
    const link = el("a", {
      href: await blobUrl(`/studies/${studyId}/amplification?metric=${encodeURIComponent(metric)}&format=csv`),
      download: `amplification-${metric}.csv`,
    });
    document.body.append(link);
    link.click();
    link.remove();
  }));
  document.getElementById("cancel").addEventListener("click", guarded(async () => {
    if (!window.confirm("Cancel this study? Queued cases are cancelled now, running ones at their next check.")) return;
    await getJson(`/studies/${studyId}/cancel`, { method: "POST" });
    say("cancel requested");
  }));
  document.getElementById("retry").addEventListener("click", guarded(async () => {
    const body = await getJson(`/studies/${studyId}/retry`, { method: "POST" });
    say(`${body.requeued} failed case(s) queued again`);
    followEvents(studyId, onEvent);
  }));
  metricSelect.addEventListener("change", guarded(renderResults));

  async function onEvent(kind, data) {
    if (data.state === "deleted") {
      say("this study has been deleted", true);
      return;
    }
    summary = { ...summary, ...data };
    renderSummary(summary);
    if (kind === "end" || data.counts.succeeded !== lastSucceeded) {
      lastSucceeded = data.counts.succeeded;
      await Promise.all([renderFailed(), renderResults()]);
    }
    if (kind === "end") say(`study ${data.state}`);
  }

  let lastSucceeded = -1;
  renderSummary(summary);
  await Promise.all([renderFailed(), renderResults()]);
  say("");
  followEvents(studyId, onEvent);
}

// ---------------------------------------------------------------- one case
async function casePage(caseId) {
  const c = await getJson(`/cases/${caseId}`);
  document.getElementById("name").textContent = `${c.defect} at ${c.speed} m/s`;
  document.getElementById("study").href = `/studies/${c.study_id}`;
  const state = document.getElementById("state");
  state.textContent = c.state + (c.error ? ` — ${c.error}` : "");
  state.className = `state ${c.state}`;
  document.getElementById("params").textContent = JSON.stringify(c.params, null, 2);
  document.getElementById("model").textContent = JSON.stringify(c.model, null, 2);
  document.getElementById("timing").textContent =
    `started ${when(c.started_at)} · finished ${when(c.finished_at)} · solver ${c.wall_time ? c.wall_time.toFixed(2) + " s" : "–"}`;
  document.getElementById("peaks").replaceChildren(...Object.entries(c.peaks).sort().map(([name, value]) =>
    el("tr", {}, el("td", {}, name), el("td", { class: "num" }, number(value)))));
  const series = await getJson(`/cases/${caseId}/series`);
  const channels = Object.keys(series.series).filter((name) => name !== "time");
  const figures = document.getElementById("histories");
  if (!channels.length) figures.append(el("p", { class: "muted" }, "No time histories stored for this case."));
  for (const channel of channels) {
    const img = el("img", { alt: `${channel}: this case and its intact baseline` });
    figures.append(el("figure", {}, img, el("figcaption", {}, `${channel} (intact baseline overlaid)`)));
    const path = `/studies/${c.study_id}/plots/history?case=${caseId}&channel=${encodeURIComponent(channel)}` +
      `&metric=${encodeURIComponent(channel)}`;
    blobUrl(path).then((url) => { img.src = url; }).catch((error) => say(error.message, true));
  }
  say("");
}

function start(page, id) {
  const run = { studies: studiesPage, study: studyPage, case: casePage }[page];
  run(id).catch((error) => say(error.message, true));
}
