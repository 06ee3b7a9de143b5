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

$("token").value = sessionStorage.getItem("gasflow-token") || "";
$("token").addEventListener("change", () => { sessionStorage.setItem("gasflow-token", $("token").value); load(); });

function setStatus(text, error) {
  $("status").textContent = text;
  $("status").className = error ? "error" : "";
}

async function api(method, path, body) {
  busy = true;
  $("busy").hidden = false;
  try {
    const headers = { "Authorization": "Bearer " + $("token").value };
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
  $("undo").disabled = !state.can_undo;
  $("redo").disabled = !state.can_redo;
  setStatus((state.reviewing ? "reviewing the prediction: accept or fix it; " : "") + `${state.clicks.length} clicks, ${state.area} px` + (state.latest_frame_id > state.frame_id ? " (a newer frame is waiting: N)" : ""));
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
  const task = $("task").value.trim();
  if (!task) { setStatus("name the task first", true); $("task").focus(); return; }
  try {
    const r = await api("POST", "accept", { task });
    const a = await r.json();
    setStatus(`stored a demonstration of ${a.task} (${a.area} px)`);
  } catch (e) { setStatus(e.message, true); }
}

// Mouse: a press without movement is a click, a drag pans.
let press = null;
view.addEventListener("contextmenu", (e) => e.preventDefault());
view.addEventListener("mousedown", (e) => { press = { x: e.offsetX, y: e.offsetY, ox, oy, button: e.button, moved: false }; $("stage").focus(); });
view.addEventListener("mousemove", (e) => {
  if (!press) return;
  const dx = e.offsetX - press.x, dy = e.offsetY - press.y;
  if (Math.abs(dx) + Math.abs(dy) > 4) press.moved = true;
  if (press.moved) { ox = press.ox + dx; oy = press.oy + dy; draw(); }
});
view.addEventListener("mouseup", (e) => {
  if (press && !press.moved) {
    if (press.button === 0) click(positiveMode, e.offsetX, e.offsetY);
    else if (press.button === 2) click(false, e.offsetX, e.offsetY);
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
$("fit").onclick = fit;
$("helpbtn").onclick = () => { $("help").hidden = !$("help").hidden; };
$("opacity").oninput = draw;
window.addEventListener("resize", draw);

document.addEventListener("keydown", (e) => {
  if (e.target.tagName === "INPUT") return; // typing a token or a task name
  const k = e.key;
  if ((e.ctrlKey || e.metaKey) && (k === "z" || k === "Z")) { e.preventDefault(); run(() => api("POST", e.shiftKey ? "redo" : "undo")); }
  else if ((e.ctrlKey || e.metaKey) && (k === "y" || k === "Y")) { e.preventDefault(); run(() => api("POST", "redo")); }
  else if (k === "Enter" || k === " ") { e.preventDefault(); accept(); }
  else if (k === "+" || k === "=") toggleSign(true);
  else if (k === "-") toggleSign(false);
  else if (k === "r" || k === "R") run(() => api("POST", "reset"));
  else if (k === "n" || k === "N") run(() => api("POST", "session"));
  else if (k === "0") fit();
  else if (k === "?") $("help").hidden = !$("help").hidden;
});

function load() { if ($("token").value) run(() => api("GET", "state")); else setStatus("enter the access token", true); }
load();
