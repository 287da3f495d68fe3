// The cyclesafe dashboard: plain JavaScript over the service's own API, no library.
"use strict";

const $ = (id) => document.getElementById(id);
const state = { grid: null, values: null, function: "nominal", dyIndex: 0, speedIndex: 0, latestJob: null, runs: null, partial: false, computingTimer: null };

function showError(message) {
  window.__errors.push(message);
  const box = $("errors");
  box.style.display = "block";
  box.textContent = message;
}

function token() { return $("token").value.trim(); }

async function api(path, options = {}) {
  const headers = Object.assign({}, options.headers || {});
  if (options.body !== undefined) headers["Content-Type"] = "application/json";
  if (options.method === "POST" && token()) headers["Authorization"] = "Bearer " + token();
  const response = await fetch(path, Object.assign({}, options, { headers }));
  if (!response.ok) {
    let detail = response.statusText;
    try { detail = (await response.json()).detail || detail; } catch (_) { /* not JSON */ }
    throw new Error(`${options.method || "GET"} ${path}: ${response.status} ${detail}`);
  }
  return response;
}
const json = async (path, options) => (await api(path, options)).json();

function cell(row, text, className) {
  const td = document.createElement("td");
  td.textContent = text;
  if (className) td.className = className;
  row.appendChild(td);
  return td;
}

// --- status and artifacts -------------------------------------------------------------
async function loadStatus() {
  const ready = await (await fetch("/readyz")).text();
  $("status").textContent = ready;
  $("status").className = "status " + (ready.startsWith("ready") ? "ok" : "bad");
  const a = await json("/v1/artifacts");
  $("replica").textContent = `v${a.version} · ${a.replica} · ${a.store} store · artifact set ${a.artifact_set.slice(0, 12)}`;
  const rows = $("artifact-rows");
  rows.replaceChildren();
  for (const x of a.artifacts) {
    const tr = document.createElement("tr");
    cell(tr, x.name);
    cell(tr, x.sha256.slice(0, 16) + "…", "muted");
    rows.appendChild(tr);
  }
  const page = await loadSets();
  showComputing(page);
}

// While the served set lacks parts (a server started with the nominal value function
// alone): what it lacks and the jobs that make it, looked at every 2 s; once the complete
// set is served, the explorer and the pictures are drawn again from it.
function showComputing(page) {
  const wasPartial = state.partial;
  state.partial = !page.complete;
  $("computing").hidden = page.complete;
  if (!page.complete) {
    const names = page.missing.map((m) => m.name);
    $("computing-missing").textContent =
      `Serving set ${page.serving.slice(0, 12)} without ${names.length} part(s): ${names.join(", ")}. ` +
      "What needs them answers 503 until the complete set is published; the server then switches to it.";
    const jobs = $("computing-jobs");
    jobs.replaceChildren();
    if (page.computing.length === 0) jobs.textContent = "No job is making them: run `cyclesafe precompute --jobs`.";
    for (const c of page.computing) {
      const line = document.createElement("div");
      const p = document.createElement("progress");
      p.max = 1;
      p.value = c.progress;
      line.append(p, ` ${c.kind} ${c.state} ${(100 * c.progress).toFixed(0)} % ${c.message || ""}`);
      jobs.appendChild(line);
    }
    // One look pending at a time, whichever call scheduled it.
    if (!state.computingTimer) {
      state.computingTimer = setTimeout(() => {
        state.computingTimer = null;
        guard(loadStatus)();
      }, 2000);
    }
  } else if (wasPartial) {
    guard(loadFunction)();
  }
}

// The published sets; "serve" switches this replica to one (a rollback is a switch to an
// older one).
async function loadSets() {
  const page = await json("/v1/artifact-sets");
  const rows = $("set-rows");
  rows.replaceChildren();
  for (const s of page.sets) {
    const tr = document.createElement("tr");
    tr.dataset.set = s.id;
    cell(tr, s.id.slice(0, 12), s.serving ? "ok" : "");
    cell(tr, s.produced_by, "muted");
    cell(tr, s.published_at, "muted");
    const actions = cell(tr, s.serving ? "serving" : "", "muted");
    if (!s.serving) {
      const b = document.createElement("button");
      b.className = "secondary";
      b.textContent = "serve";
      b.addEventListener("click", guard(() => switchTo(s.id)));
      actions.appendChild(b);
    }
    rows.appendChild(tr);
  }
  return page;
}

async function switchTo(id) {
  $("reload-answer").textContent = `switching to ${id.slice(0, 12)}…`;
  const r = await json("/v1/artifacts/reload", { method: "POST", body: JSON.stringify({ artifact_set: id }) });
  $("reload-answer").textContent = `serving ${r.artifact_set.slice(0, 12)} (loaded in ${r.load_s.toFixed(1)} s)`;
  await loadStatus();
  await loadFunction();
}

// --- the value-function explorer ------------------------------------------------------
// A .npy (format 1.0/2.0, little-endian float32, C order) as its shape and values.
function parseNpy(buffer) {
  const bytes = new Uint8Array(buffer);
  const view = new DataView(buffer);
  const major = bytes[6];
  const headerLength = major === 1 ? view.getUint16(8, true) : view.getUint32(8, true);
  const start = major === 1 ? 10 : 12;
  const header = new TextDecoder().decode(bytes.slice(start, start + headerLength));
  if (!header.includes("'<f4'")) throw new Error("expected little-endian float32: " + header);
  const shape = header.match(/'shape': \(([^)]*)\)/)[1].split(",").filter((s) => s.trim()).map(Number);
  return { shape, values: new Float32Array(buffer, start + headerLength) };
}

const PLOT = { left: 52, right: 12, top: 10, bottom: 36 };

function coordinate(axis, i) { return axis.min + (i * (axis.max - axis.min)) / (axis.nodes - 1); }

// The plane drawn: the grid's dx axis against dv. In the paper's game dv is an axis; in the
// game with speed the slice is at one vehicle speed v, and dv = vc - v runs over the vc axis
// shifted by v (the relative speeds that exist there).
function isSpeedGame() { return state.grid.game === "speed-4d"; }

function sliceSpeed() { return isSpeedGame() ? coordinate(state.grid.axes[3], state.speedIndex) : null; }

function plane() {
  const [ax, a1] = state.grid.axes;
  const v = sliceSpeed();
  const av = v === null ? a1 : { min: a1.min - v, max: a1.max - v, nodes: a1.nodes };
  return { ax, av };
}

// V at node (i, j) of the plane at the chosen dy (and speed).
function planeValue(i, j) {
  const [n0, n1, n2, n3] = state.grid.shape;
  const k = state.dyIndex;
  return isSpeedGame() ? state.values[((i * n1 + j) * n2 + k) * n3 + state.speedIndex] : state.values[(i * n1 + j) * n2 + k];
}

function drawSlice() {
  const canvas = $("slice");
  const ctx = canvas.getContext("2d");
  const { ax, av } = plane();
  const [n0, n1] = state.grid.shape;
  const w = canvas.width - PLOT.left - PLOT.right;
  const h = canvas.height - PLOT.top - PLOT.bottom;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  // The colour scale of Figure 1: white at 0, full at 10 m and beyond.
  const vmax = 10;
  const cw = w / n0;
  const ch = h / n1;
  for (let i = 0; i < n0; i++) {
    for (let j = 0; j < n1; j++) {
      const v = planeValue(i, j);
      if (v <= 0) {
        ctx.fillStyle = "rgb(200, 60, 50)";
      } else {
        const s = Math.min(1, v / vmax);
        ctx.fillStyle = `rgb(${Math.round(235 - 170 * s)}, ${Math.round(240 - 120 * s)}, ${Math.round(250 - 60 * s)})`;
      }
      ctx.fillRect(PLOT.left + i * cw, PLOT.top + h - (j + 1) * ch, Math.ceil(cw), Math.ceil(ch));
    }
  }
  ctx.strokeStyle = "#5b6475";
  ctx.strokeRect(PLOT.left, PLOT.top, w, h);
  ctx.fillStyle = "#1d2433";
  ctx.font = "12px system-ui, sans-serif";
  ctx.textAlign = "center";
  for (const f of [0, 0.25, 0.5, 0.75, 1]) {
    ctx.fillText((ax.min + f * (ax.max - ax.min)).toFixed(1), PLOT.left + f * w, PLOT.top + h + 14);
  }
  ctx.fillText("dx [m]", PLOT.left + w / 2, PLOT.top + h + 30);
  ctx.textAlign = "right";
  for (const f of [0, 0.25, 0.5, 0.75, 1]) {
    ctx.fillText((av.min + f * (av.max - av.min)).toFixed(1), PLOT.left - 6, PLOT.top + h - f * h + 4);
  }
  ctx.save();
  ctx.translate(12, PLOT.top + h / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.textAlign = "center";
  ctx.fillText("dv [m/s]", 0, 0);
  ctx.restore();
}

// The options of a select over an axis's nodes, once, the one nearest `near` chosen.
function fillAxis(select, axis, near) {
  if (select.options.length !== 0) return;
  let best = 0;
  for (let k = 0; k < axis.nodes; k++) {
    const option = document.createElement("option");
    option.value = String(k);
    option.textContent = coordinate(axis, k).toFixed(2);
    select.appendChild(option);
    if (Math.abs(coordinate(axis, k) - near) < Math.abs(coordinate(axis, best) - near)) best = k;
  }
  select.value = String(best);
}

async function loadFunction() {
  state.function = $("function").value;
  const index = await json("/v1/value-functions");
  const info = index.value_functions.find((v) => v.name === state.function);
  if (!info) {
    const why = index.missing.includes(state.function) ? "is not served yet: it is being computed" : "is not loaded";
    showError(`the ${state.function} value function ${why}`);
    return;
  }
  const buffer = await (await api(info.href)).arrayBuffer();
  const npy = parseNpy(buffer);
  state.grid = { shape: npy.shape, axes: info.axes, game: info.game };
  state.values = npy.values;
  // Figure 1's lateral range: the layer nearest -1.5 m; the speed nearest 10 m/s.
  fillAxis($("dy"), info.axes[2], -1.5);
  state.dyIndex = Number($("dy").value);
  $("speed-choice").hidden = !isSpeedGame();
  if (isSpeedGame()) {
    fillAxis($("speed"), info.axes[3], 10);
    state.speedIndex = Number($("speed").value);
  }
  drawSlice();
  const dyValue = coordinate(info.axes[2], state.dyIndex);
  const at = isSpeedGame() ? `dy=${dyValue}&speed=${sliceSpeed()}` : `dy=${dyValue}`;
  // The pictures show both value functions: drawn once both are served (the banner's
  // completion draws them).
  for (const [id, picture] of [["figure1", "value-slice"], ["time-map", "time-to-unsafe"]]) {
    if (index.missing.length > 0) {
      $(id).removeAttribute("src");
      $(id).title = "drawn once the complete artifact set is served";
    } else {
      $(id).title = "";
      await showPicture($(id), `/v1/pictures/${picture}?${at}`);
    }
  }
}

async function showPicture(img, path) {
  const blob = await (await api(path)).blob();
  if (img.src.startsWith("blob:")) URL.revokeObjectURL(img.src);
  img.src = URL.createObjectURL(blob);
}

async function explore(event) {
  if (!state.grid) return;
  const canvas = $("slice");
  const rect = canvas.getBoundingClientRect();
  const px = ((event.clientX - rect.left) * canvas.width) / rect.width;
  const py = ((event.clientY - rect.top) * canvas.height) / rect.height;
  const w = canvas.width - PLOT.left - PLOT.right;
  const h = canvas.height - PLOT.top - PLOT.bottom;
  const fx = (px - PLOT.left) / w;
  const fv = 1 - (py - PLOT.top) / h;
  if (fx < 0 || fx > 1 || fv < 0 || fv > 1) return;
  const { ax, av } = plane();
  const ay = state.grid.axes[2];
  const round = (x) => Math.round(x * 1000) / 1000;
  const s = { dx: round(ax.min + fx * (ax.max - ax.min)), dv: round(av.min + fv * (av.max - av.min)), dy: round(coordinate(ay, state.dyIndex)) };
  if (isSpeedGame()) s.speed = round(sliceSpeed());
  const answer = await json("/v1/safety/value", { method: "POST", body: JSON.stringify({ function: state.function, state: s }) });
  const stateCell = $("point-state");
  stateCell.textContent = `dx ${s.dx} m, dv ${s.dv} m/s, dy ${s.dy} m` + (isSpeedGame() ? `, speed ${s.speed} m/s` : "");
  stateCell.dataset.state = JSON.stringify(s);
  $("point-value").textContent = `${answer.value.toFixed(4)} m`;
  $("point-value").dataset.value = String(answer.value);
  $("point-unsafe").textContent = answer.unsafe ? "yes: the cyclist can force a collision" : "no";
  $("point-unsafe").className = answer.unsafe ? "bad" : "ok";
  const t = answer.time_to_unsafe;
  $("point-time").textContent = t === null ? `safe for the whole ${answer.horizon} s horizon` : `${t.toFixed(2)} s`;
  $("point-time").dataset.time = t === null ? "" : String(t);
  const u = answer.optimal_control;
  const yaw = u.yaw === undefined ? "" : `, yaw ${u.yaw.toFixed(3)} rad`;
  $("point-control").textContent = `accel ${u.accel.toFixed(2)} m/s², lateral velocity ${u.lateral_velocity.toFixed(2)} m/s${yaw}`;
}

// --- jobs, Table I and events ---------------------------------------------------------
async function submitEvaluation() {
  try {
    const job = await json("/v1/jobs", { method: "POST", body: JSON.stringify({ kind: "evaluate" }) });
    $("submit-answer").textContent = `submitted ${job.id.slice(0, 8)}`;
    await refreshJobs();
  } catch (e) {
    $("submit-answer").textContent = e.message;
  }
}

async function cancel(id) {
  try {
    await api(`/v1/jobs/${id}/cancel`, { method: "POST" });
    await refreshJobs();
  } catch (e) {
    $("submit-answer").textContent = e.message;
  }
}

async function refreshJobs() {
  const page = await json("/v1/jobs?limit=10");
  const rows = $("job-rows");
  rows.replaceChildren();
  for (const j of page.jobs) {
    const tr = document.createElement("tr");
    tr.dataset.job = j.id;
    tr.dataset.status = j.status;
    cell(tr, j.kind);
    cell(tr, j.status, j.status === "succeeded" ? "ok" : j.status === "failed" ? "bad" : "");
    const p = document.createElement("progress");
    p.max = 1;
    p.value = j.progress;
    cell(tr, "").appendChild(p);
    cell(tr, j.message || "", "muted");
    cell(tr, j.replica || "", "muted");
    const actions = cell(tr, "");
    if (j.status === "enqueued" || j.status === "processing") {
      const b = document.createElement("button");
      b.className = "secondary";
      b.textContent = "cancel";
      b.addEventListener("click", () => cancel(j.id));
      actions.appendChild(b);
    }
    rows.appendChild(tr);
  }
  // A newly finished evaluation: the stored runs again, the newest shown.
  const latest = page.jobs.find((j) => j.kind === "evaluate" && j.status === "succeeded");
  if (latest && latest.id !== state.latestJob) {
    state.latestJob = latest.id;
    await loadRuns(true);
  }
}

// Every stored run (from `cyclesafe evaluate` or a job), newest first; `newest` shows the
// newest, otherwise the one picked stays.
async function loadRuns(newest) {
  const page = await json("/v1/evaluations?limit=100");
  const select = $("run");
  const picked = select.value;
  select.replaceChildren();
  for (const r of page.runs) {
    const option = document.createElement("option");
    option.value = String(r.id);
    option.textContent = `run ${r.id} · ${r.created_at.slice(0, 19)} · ${r.produced_by || "unknown"}`;
    select.appendChild(option);
  }
  state.runs = page.runs;
  if (!page.runs.length) return;
  select.value = newest || !picked ? String(page.runs[0].id) : picked;
  await showRun();
}

// Markdown of Table I (pipe tables and text) as HTML.
function renderMarkdown(markdown) {
  const out = document.createElement("div");
  let table = null;
  for (const line of markdown.split("\n")) {
    if (line.startsWith("|")) {
      const cells = line.split("|").slice(1, -1).map((c) => c.trim());
      if (cells.every((c) => /^:?-+:?$/.test(c))) continue;
      if (!table) { table = document.createElement("table"); out.appendChild(table); }
      const tr = document.createElement("tr");
      for (const c of cells) {
        const td = document.createElement(table.rows.length === 0 ? "th" : "td");
        td.textContent = c.replaceAll("**", "");
        tr.appendChild(td);
      }
      table.appendChild(tr);
    } else {
      table = null;
      if (line.trim()) {
        const p = document.createElement("p");
        p.textContent = line.replaceAll("**", "");
        out.appendChild(p);
      }
    }
  }
  return out;
}

async function showRun() {
  const id = $("run").value;
  if (!id) return;
  const r = await json(`/v1/evaluations/${id}`);
  r.run_id = r.id;
  const set = r.artifact_set ? `artifact set ${r.artifact_set.slice(0, 12)}` : "artifact set not recorded";
  $("run-origin").textContent = `${r.produced_by || "stored before producers were recorded"} · ${set}`;
  const body = $("table1-body");
  body.classList.remove("muted");
  body.replaceChildren(renderMarkdown(r.summary.markdown));
  body.dataset.run = String(r.run_id);
  const select = $("event");
  select.replaceChildren();
  for (const id of [...new Set(r.rows.map((row) => row.event_id))]) {
    const option = document.createElement("option");
    option.value = String(id);
    option.textContent = `event ${id}`;
    select.appendChild(option);
  }
  select.dataset.run = String(r.run_id);
  await showEvent();
}

async function showEvent() {
  const select = $("event");
  if (!select.value) return;
  await showPicture($("event-picture"), `/v1/pictures/event/${select.value}?run=${select.dataset.run}`);
  // The scene it was seen in: its kind and every event of it.
  const detail = await json(`/v1/events/${select.value}`);
  const scene = detail.scene;
  $("event-scene").textContent = !scene
    ? "no scene recorded (imported before scenes)"
    : scene.cyclists === 1
      ? "a scene of one cyclist"
      : `scene ${scene.id}: ${scene.kind.replace("_", " ")}, ${scene.cyclists} cyclists (events ${scene.events.join(", ")})`;
}

const guard = (f) => (...args) => f(...args).catch((e) => showError(e.message));

window.addEventListener("DOMContentLoaded", () => {
  $("token").value = localStorage.getItem("cyclesafe-token") || "";
  $("token").addEventListener("change", () => localStorage.setItem("cyclesafe-token", token()));
  $("function").addEventListener("change", guard(loadFunction));
  $("dy").addEventListener("change", guard(loadFunction));
  $("speed").addEventListener("change", guard(loadFunction));
  $("slice").addEventListener("click", guard(explore));
  $("submit").addEventListener("click", guard(submitEvaluation));
  $("event").addEventListener("change", guard(showEvent));
  $("run").addEventListener("change", guard(showRun));
  guard(() => loadRuns(false))();
  guard(loadStatus)();
  guard(loadFunction)();
  guard(refreshJobs)();
  setInterval(guard(refreshJobs), 1000);
  setInterval(guard(loadStatus), 10000);
});
