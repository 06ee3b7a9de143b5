// The teaching page: draws the frame, the mask overlay and the click markers; sends clicks to
// the JSON API with the token in the Authorization header (never in a cookie).
"use strict";

const $ = (id) => document.getElementById(id);
const view = $("view");
const ctx = view.getContext("2d");
const frame = new Image();
const overlay = document.createElement("canvas");
let state = null;      // the server's SessionState
let positiveMode = true;
let busy = false;
let scale = 1, ox = 0, oy = 0; // screen = image * scale + offset

let tasks = [];        // the task picker's list: {name, demonstrations, adaptation}
let stored = 0;        // demonstrations stored from this page

// A link may carry the token in its fragment (never sent to the server): keep it in
// sessionStorage and drop it from the address bar.
const fragment = new URLSearchParams(location.hash.slice(1));
if (fragment.get("token")) {
  sessionStorage.setItem("gasflow-token", fragment.get("token"));
  history.replaceState(null, "", location.pathname + location.search);
}
$("token").value = sessionStorage.getItem("gasflow-token") || "";
$("token").addEventListener("change", () => { sessionStorage.setItem("gasflow-token", $("token").value); load(); });

// One click session per tab: a random id (getRandomValues works without HTTPS, unlike
// randomUUID), kept in sessionStorage so a reload finds its clicks again.
function newSession() {
  const bytes = crypto.getRandomValues(new Uint8Array(16));
  sessionStorage.setItem("gasflow-session", Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join(""));
  return sessionStorage.getItem("gasflow-session");
}
let sessionId = sessionStorage.getItem("gasflow-session") || newSession();
// A duplicated tab copies sessionStorage, and with it the click session: a tab that holds the
// id answers a newcomer that asks for it, and the newcomer takes a fresh one (a reload asks
// too, and nobody answers).
const tabs = typeof BroadcastChannel === "function" ? new BroadcastChannel("gasflow-session") : null;
if (tabs) {
  tabs.onmessage = (e) => {
    if (e.data.ask === sessionId) {
      tabs.postMessage({ taken: sessionId });
    } else if (e.data.taken === sessionId) {
      sessionId = newSession();
      load();
    }
  };
  tabs.postMessage({ ask: sessionId });
}

function setStatus(text, error) {
  $("status").textContent = text;
  $("status").className = error ? "error" : "";
}

async function api(method, path, body) {
  busy = true;
  $("busy").hidden = false;
  try {
    const headers = { "Authorization": "Bearer " + $("token").value, "X-Gasflow-Session": sessionId };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    const r = await fetch("/api/" + path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
    if (r.status === 401) throw new Error("enter a valid access token");
    if (!r.ok) {
      let msg = r.statusText;
      try { msg = (await r.json()).error || msg; } catch (_) {}
      throw new Error(msg);
    }
    return r;
  } finally {
    busy = false;
    $("busy").hidden = true;
  }
}

async function showState(r) {
  const next = await r.json();
  const newFrame = !state || state.frame_id !== next.frame_id;
  state = next;
  decodeMask();
  if (newFrame) await loadFrame();
  view.dataset.frameId = state.frame_id;
  view.dataset.clicks = state.clicks.length;
  view.dataset.area = state.area;
  $("review").disabled = state.review_frame_id == null;
  if (state.prediction_task && tasks.some((t) => t.name === state.prediction_task)) $("task").value = state.prediction_task;
  $("undo").disabled = !state.can_undo;
  $("redo").disabled = !state.can_redo;
  setStatus((state.reviewing ? `reviewing the prediction${state.prediction_task ? " for " + state.prediction_task : ""}: accept or fix it; ` : "") + `${state.clicks.length} clicks, ${state.area} px` + (state.latest_frame_id > state.frame_id ? " (a newer frame is waiting: N)" : ""));
  draw();
}

function loadFrame() {
  return api("GET", "frame.png").then((r) => r.blob()).then((blob) => new Promise((resolve) => {
    frame.onload = () => { fit(); resolve(); };
    frame.src = URL.createObjectURL(blob);
  }));
}

function decodeMask() {
  overlay.width = state.width;
  overlay.height = state.height;
  const octx = overlay.getContext("2d");
  const img = octx.createImageData(state.width, state.height);
  let i = 0, on = false;
  for (const run of state.mask_rle) {
    if (on) for (let k = 0; k < run; k++) { const p = (i + k) * 4; img.data[p] = 0; img.data[p + 1] = 220; img.data[p + 2] = 90; img.data[p + 3] = 255; }
    i += run;
    on = !on;
  }
  octx.putImageData(img, 0, 0);
}

function fit() {
  const w = view.clientWidth, h = view.clientHeight;
  if (!state || !w || !h) return;
  scale = Math.min(w / state.width, h / state.height);
  ox = (w - state.width * scale) / 2;
  oy = (h - state.height * scale) / 2;
  draw();
}

function draw() {
  view.width = view.clientWidth;
  view.height = view.clientHeight;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, view.width, view.height);
  if (!state) return;
  ctx.setTransform(scale, 0, 0, scale, ox, oy);
  ctx.imageSmoothingEnabled = scale < 2;
  if (frame.complete && frame.naturalWidth) ctx.drawImage(frame, 0, 0);
  ctx.globalAlpha = parseFloat($("opacity").value);
  ctx.drawImage(overlay, 0, 0);
  ctx.globalAlpha = 1;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  for (const c of state.clicks) {
    const x = (c.x + 0.5) * scale + ox, y = (c.y + 0.5) * scale + oy;
    ctx.beginPath();
    ctx.arc(x, y, 6, 0, 2 * Math.PI);
    ctx.fillStyle = c.positive ? "#2ecc71" : "#e74c3c";
    ctx.fill();
    ctx.lineWidth = 2;
    ctx.strokeStyle = "#fff";
    ctx.stroke();
    ctx.fillStyle = "#fff";
    ctx.font = "bold 10px sans-serif";
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.fillText(c.positive ? "+" : "−", x, y);
  }
}

// Where image pixel (x, y) lies on the page (for tests and tools).
function imageToClient(x, y) {
  const r = view.getBoundingClientRect();
  return { x: r.left + (x + 0.5) * scale + ox, y: r.top + (y + 0.5) * scale + oy };
}

async function click(positive, sx, sy) {
  if (!state || busy) return;
  const x = Math.floor((sx - ox) / scale), y = Math.floor((sy - oy) / scale);
  if (x < 0 || y < 0 || x >= state.width || y >= state.height) return;
  await run(() => api("POST", "click", { x, y, positive }));
}

async function run(f) {
  try { await showState(await f()); } catch (e) { setStatus(e.message, true); }
}

async function accept() {
  if (!state || busy) return;
  const task = $("task").value;
  if (!task) { setStatus("create or pick a task first", true); $("taskname").focus(); return; }
  try {
    const r = await api("POST", "accept", { task });
    const a = await r.json();
    stored += 1;
    document.body.dataset.stored = stored;
    document.body.dataset.lastStored = a.task + "/" + a.id;
    setStatus(`stored demonstration ${a.id} of ${a.task} (${a.area} px)` + (a.published ? ", sent to the model" : ""));
    await loadTasks(task);
  } catch (e) { setStatus(e.message, true); }
}

// The task picker: names with their demonstration counts and the model's adaptation status.
function plural(n, word) { return `${n} ${word}${n === 1 ? "" : "s"}`; }
function adaptationText(a) {
  const details = (a) => [plural(a.steps, "step"), a.loss != null ? `loss ${a.loss.toPrecision(3)}` : null, a.seconds != null ? `${a.seconds.toFixed(1)} s` : null].filter((d) => d).join(", ");
  switch (a && a.state) {
    case "adapting": return `adapting on ${plural(a.demonstrations, "demonstration")}… (${details(a)})`;
    case "adapted": return `adapted to ${plural(a.demonstrations, "demonstration")} (${details(a)})`;
    case "failed": return "adaptation failed: " + a.reason;
    default: return "not adapted";
  }
}

function showTasks(list, select) {
  tasks = list.tasks;
  const keep = select || $("task").value;
  $("task").replaceChildren(...tasks.map((t) => {
    const o = document.createElement("option");
    o.value = t.name;
    o.textContent = `${t.name} (${t.demonstrations})`;
    return o;
  }));
  if (tasks.some((t) => t.name === keep)) $("task").value = keep;
  showTaskInfo();
}

function showTaskInfo() {
  const t = tasks.find((t) => t.name === $("task").value);
  $("taskinfo").textContent = t ? `${plural(t.demonstrations, "demonstration")}, ${adaptationText(t.adaptation)}` : "no task yet: create one";
  $("taskinfo").dataset.demonstrations = t ? t.demonstrations : 0;
}

async function loadTasks(select) {
  try { showTasks(await (await api("GET", "tasks")).json(), select); } catch (e) { setStatus(e.message, true); }
}

// The adaptation status changes on the server's side: refresh the picker quietly (no busy
// indicator, errors left to the next action) while the page is visible and idle.
const TASK_POLL_MS = 2000;
setInterval(async () => {
  if (busy || document.visibilityState !== "visible" || !$("token").value) return;
  try {
    const r = await fetch("/api/tasks", { headers: { "Authorization": "Bearer " + $("token").value } });
    const list = await r.json();
    // Unchanged: leave the picker alone (an open drop-down would close).
    if (r.ok && !busy && JSON.stringify(list.tasks) !== JSON.stringify(tasks)) showTasks(list);
  } catch (_) {}
}, TASK_POLL_MS);

async function createTask() {
  const name = $("taskname").value.trim();
  if (!name) { setStatus("type a task name first", true); $("taskname").focus(); return; }
  try {
    showTasks(await (await api("POST", "tasks", { name })).json(), name);
    $("taskname").value = "";
    setStatus(`created task ${name}`);
  } catch (e) { setStatus(e.message, true); }
}

async function renameTask() {
  const from = $("task").value, to = $("taskname").value.trim();
  if (!from || !to) { setStatus("pick a task and type its new name", true); return; }
  try {
    showTasks(await (await api("POST", "tasks/rename", { from, to })).json(), to);
    $("taskname").value = "";
    setStatus(`renamed ${from} to ${to}`);
  } catch (e) { setStatus(e.message, true); }
}

// Mouse: a press without movement is a click, a drag pans.
let press = null;
view.addEventListener("contextmenu", (e) => e.preventDefault());
// Focus without scrolling: a scroll between press and release would move the click.
view.addEventListener("mousedown", (e) => { press = { x: e.offsetX, y: e.offsetY, ox, oy, button: e.button, moved: false }; $("stage").focus({ preventScroll: true }); });
view.addEventListener("mousemove", (e) => {
  if (!press) return;
  const dx = e.offsetX - press.x, dy = e.offsetY - press.y;
  if (Math.abs(dx) + Math.abs(dy) > 4) press.moved = true;
  if (press.moved) { ox = press.ox + dx; oy = press.oy + dy; draw(); }
});
view.addEventListener("mouseup", (e) => {
  if (press && !press.moved) {
    if (press.button === 0) click(positiveMode, press.x, press.y);
    else if (press.button === 2) click(false, press.x, press.y);
  }
  press = null;
});
view.addEventListener("wheel", (e) => {
  e.preventDefault();
  const f = Math.exp(-e.deltaY * 0.0015);
  const nx = e.offsetX - (e.offsetX - ox) * f, ny = e.offsetY - (e.offsetY - oy) * f;
  scale *= f; ox = nx; oy = ny;
  draw();
}, { passive: false });

function toggleSign(positive) {
  positiveMode = positive === undefined ? !positiveMode : positive;
  $("sign").textContent = positiveMode ? "mode: + object" : "mode: − background";
}

$("sign").onclick = () => toggleSign();
$("undo").onclick = () => run(() => api("POST", "undo"));
$("redo").onclick = () => run(() => api("POST", "redo"));
$("reset").onclick = () => run(() => api("POST", "reset"));
$("accept").onclick = accept;
$("newframe").onclick = () => run(() => api("POST", "session"));
$("review").onclick = () => run(() => api("POST", "review"));
$("createtask").onclick = createTask;
$("renametask").onclick = renameTask;
$("task").onchange = showTaskInfo;
$("taskname").addEventListener("keydown", (e) => { if (e.key === "Enter") { e.preventDefault(); createTask(); } });
$("fit").onclick = fit;
$("helpbtn").onclick = () => { $("help").hidden = !$("help").hidden; };
$("opacity").oninput = draw;
window.addEventListener("resize", draw);

document.addEventListener("keydown", (e) => {
  if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return; // typing a token or a task name, picking a task
  const k = e.key;
  if ((e.ctrlKey || e.metaKey) && (k === "z" || k === "Z")) { e.preventDefault(); run(() => api("POST", e.shiftKey ? "redo" : "undo")); }
  else if ((e.ctrlKey || e.metaKey) && (k === "y" || k === "Y")) { e.preventDefault(); run(() => api("POST", "redo")); }
  else if (k === "Enter" || k === " ") { e.preventDefault(); accept(); }
  else if (k === "+" || k === "=") toggleSign(true);
  else if (k === "-") toggleSign(false);
  else if (k === "r" || k === "R") run(() => api("POST", "reset"));
  else if (k === "n" || k === "N") run(() => api("POST", "session"));
  else if (k === "v" || k === "V") run(() => api("POST", "review"));
  else if (k === "0") fit();
  else if (k === "?") $("help").hidden = !$("help").hidden;
});

function load() {
  if (!$("token").value) { setStatus("enter the access token", true); return; }
  loadTasks().then(() => run(() => api("GET", "state")));
}
load();
