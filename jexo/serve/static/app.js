// The therapist's page: live state from /ws, commands to /api/*. Plain JS, no build step.
// The slider ranges and ramp rates come from /api/config (jexo.names.COMMAND_RANGES); the
// session cookie set at login authorises every request and the websocket.
"use strict";

const TITLES = {step_height: "Step height", step_length: "Step length",
  step_clearance: "Step clearance", step_velocity: "Step velocity"};
let KINDS = [];  // feature kind, title, SI -> clinical factor, clinical unit, slider range
let CONFIG = null;
const SIDES = [["l", "left"], ["r", "right"]];
const JOINT_LABELS = {hip_l: "hip L", hip_r: "hip R", knee_l: "knee L", knee_r: "knee R"};
const K_MAX = {hip: 80, knee: 60}, D_MAX = {hip: 8, knee: 6};  // K_S, D_S (paper Sec. II-D)
const HISTORY_S = 10;

const history = [];  // {t, mu, sigma} in SI units
let features = [];
let lastSeq = null, lastSampleAt = 0;  // the newest sample seen, and when
let pending = 0;  // requests in flight: don't let the stream overwrite what the user set
window.jexo = {frames: 0, state: null};  // for tests and the curious

const $ = (id) => document.getElementById(id);
const fmt = (x, digits = 1) => (x === null || x === undefined ? "–" : x.toFixed(digits));

function buildPage() {
  KINDS = Object.entries(CONFIG.ranges).map(([kind, r]) => [kind, TITLES[kind] ?? kind,
    r.clinical_scale, r.clinical_unit, r.min * r.clinical_scale, r.max * r.clinical_scale]);
  const plots = $("plots"), tbody = document.querySelector("#overrides tbody");
  for (const [kind, title, , unit, lo, hi] of KINDS) {
    plots.insertAdjacentHTML("beforeend", `<div class="plot"><span class="title">${title}</span>
      <span class="muted">[${unit}]</span> <span id="readout-${kind}" class="muted"></span>
      <canvas id="plot-${kind}" width="640" height="120"></canvas></div>`);
    for (const [side, sideName] of SIDES) {
      const name = `${kind}_${side}`;
      tbody.insertAdjacentHTML("beforeend", `<tr id="row-${name}">
        <td>${title.toLowerCase()} ${sideName}</td>
        <td><input type="checkbox" id="on-${name}" aria-label="override ${name}"></td>
        <td><input type="range" id="slider-${name}" min="${lo}" max="${hi}" step="0.5"
             aria-label="${name} [${unit}]"> <output id="value-${name}"></output> ${unit}</td>
        <td id="live-${name}" class="num"></td></tr>`);
      const slider = $(`slider-${name}`), box = $(`on-${name}`);
      slider.addEventListener("input", () => { $(`value-${name}`).textContent = slider.value; });
      slider.addEventListener("change", () => {
        box.checked = true;
        setOverride(name, Number(slider.value) / 100);
      });
      box.addEventListener("change", () =>
        setOverride(name, box.checked ? Number(slider.value) / 100 : null));
    }
  }
  $("phase").innerHTML = SIDES.map(([s, n]) => `<div class="phase-row"><span>${n}</span>
    <div class="bar ${s}"><div id="phase-bar-${s}"></div></div>
    <span id="phase-${s}" class="num"></span></div>`).join("");
  $("impedance").innerHTML = Object.entries(JOINT_LABELS).map(([j, label]) =>
    `<div class="phase-row"><span style="width:52px">${label}</span>
     <div class="bar k"><div id="K-bar-${j}"></div></div><span id="K-${j}" class="num"></span>
     </div><div class="phase-row"><span style="width:52px"></span>
     <div class="bar d"><div id="D-bar-${j}"></div></div><span id="D-${j}" class="num"></span>
     </div>`).join("");
  const advance = $("phase-advance");
  [advance.min, advance.max] = CONFIG.phase_advance_range;
  const rates = CONFIG.ramp.rates_si_per_s;
  $("ramp-note").textContent = `Changes ramp at ${100 * rates.step_length} cm/s (length, ` +
    `height, clearance), ${100 * rates.step_velocity} cm/s per s (velocity), ` +
    `${CONFIG.ramp.phase_advance_pct_per_s} %/s (phase); if this page disconnects, ` +
    `commands ${CONFIG.on_disconnect === "hold" ? "hold" : "ramp back to self-selected"}.`;
  advance.addEventListener("input", () => {
    $("phase-advance-value").textContent = `${Number(advance.value).toFixed(1)} %`;
  });
  advance.addEventListener("change", () => post("/api/phase_advance",
    {delta: Number(advance.value)}));
  $("reset").addEventListener("click", () => post("/api/reset", {}));
}

async function post(url, body) {
  pending++;
  try {
    const response = await fetch(url, {method: "POST", body: JSON.stringify(body),
      headers: {"Content-Type": "application/json"}});
    if (response.status === 401) { location.replace("/"); return; }
    const answer = await response.json();
    $("error").textContent = response.ok ? "" : answer.error;
    if (response.ok) syncCommand(answer.command, true);
    refreshChanges();
  } catch (err) {
    $("error").textContent = `request failed: ${err}`;
  } finally {
    pending--;
  }
}

const setOverride = (name, value) => post("/api/override", {feature: name, value});

function syncCommand(command, force = false) {
  if (pending > 0 && !force) return;
  for (const [kind] of KINDS) for (const [side] of SIDES) {
    const name = `${kind}_${side}`, on = name in command.overrides;
    $(`on-${name}`).checked = on;
    $(`row-${name}`).classList.toggle("on", on);
    if (on) setSlider(name, command.overrides[name] * 100);
  }
  const advance = $("phase-advance");
  if (document.activeElement !== advance) {
    advance.value = command.phase_advance;
    $("phase-advance-value").textContent = `${command.phase_advance.toFixed(1)} %`;
  }
}

function setSlider(name, clinical) {
  const slider = $(`slider-${name}`);
  if (document.activeElement === slider) return;  // the therapist is moving it
  slider.value = clinical;
  $(`value-${name}`).textContent = Number(slider.value).toFixed(1);
}

async function refreshChanges() {
  const response = await fetch("/api/changes");
  if (!response.ok) return;
  const changes = await response.json();
  $("changes").innerHTML = changes.slice(-12).reverse().map((c) =>
    `<li>${c.time_utc.slice(11, 23)} ${c.action} ${c.feature ?? c.by ?? ""}
      ${c.value ?? c.delta ?? ""}</li>`).join("");
}

function onState(state) {
  window.jexo.frames++;
  window.jexo.state = state;
  $("status").textContent = state.status;
  $("status").className = `badge ${state.status === "ok" ? "" : "warn"}`;
  syncCommand(state.command);
  if (!state.mu_f) return;
  for (const [kind] of KINDS) for (const [side] of SIDES) {  // applied != target: ramping
    const name = `${kind}_${side}`, target = state.command.overrides[name];
    const applied = state.applied.overrides[name];
    $(`row-${name}`).classList.toggle("ramping", (target === undefined) !== (applied === undefined)
      || (target !== undefined && Math.abs(target - applied) > 1e-6));
  }
  features = state.features;
  const sampleKey = `${state.seq}@${state.sample_time_s}`;
  if (sampleKey === lastSeq) {  // no new sample since the last frame: nothing to plot
    if (state.server_time_unix_s - lastSampleAt > 0.5) {
      $("status").textContent = "no samples";
      $("status").className = "badge warn";
    }
    return;
  }
  lastSeq = sampleKey;
  lastSampleAt = state.server_time_unix_s;
  $("stepinfo").textContent = `seq ${state.seq} · step ${fmt(state.step_latency_ms, 2)} ms`;
  history.push({t: state.server_time_unix_s, mu: state.mu_f, sigma: state.sigma_f});
  while (history.length && history[0].t < state.server_time_unix_s - HISTORY_S) history.shift();
  for (const [kind, , scale, unit] of KINDS) {
    const parts = SIDES.map(([side]) => {
      const i = features.indexOf(`${kind}_${side}`), mu = state.mu_f[i];
      const text = mu === null ? "–" : (mu * scale).toFixed(1);
      $(`live-${kind}_${side}`).textContent = `${text} ${unit}`;
      if (!$(`on-${kind}_${side}`).checked && mu !== null) setSlider(`${kind}_${side}`, mu * scale);
      return `${side.toUpperCase()} ${text}`;
    });
    $(`readout-${kind}`).textContent = parts.join("  ");
  }
  for (const [side] of SIDES) {
    const pct = state.gait_phase_pct[side];
    $(`phase-${side}`).textContent = `${fmt(pct)} %`;
    $(`phase-bar-${side}`).style.width = `${pct ?? 0}%`;
  }
  state.joints.forEach((joint, i) => {
    const kind = joint.split("_")[0];
    $(`K-${joint}`).textContent = `K ${fmt(state.K[i])} Nm/rad`;
    $(`D-${joint}`).textContent = `D ${fmt(state.D[i], 2)} Nms/rad`;
    $(`K-bar-${joint}`).style.width = `${100 * (state.K[i] ?? 0) / K_MAX[kind]}%`;
    $(`D-bar-${joint}`).style.width = `${100 * (state.D[i] ?? 0) / D_MAX[kind]}%`;
  });
}

function draw() {
  const now = history.length ? history[history.length - 1].t : 0;
  for (const [kind, , scale] of KINDS) {
    const canvas = $(`plot-${kind}`), ctx = canvas.getContext("2d");
    const w = canvas.width, h = canvas.height;
    ctx.clearRect(0, 0, w, h);
    const series = SIDES.map(([side]) => {
      const i = features.indexOf(`${kind}_${side}`);
      return history.filter((p) => p.mu[i] !== null).map((p) =>
        ({t: p.t, mu: p.mu[i] * scale, sd: (p.sigma[i] ?? 0) * scale}));
    });
    const values = series.flat().flatMap((p) => [p.mu - p.sd, p.mu + p.sd]);
    if (!values.length) continue;
    let lo = Math.min(...values), hi = Math.max(...values);
    const pad = Math.max(0.5, 0.1 * (hi - lo));
    lo -= pad; hi += pad;
    const x = (t) => w * (1 - (now - t) / HISTORY_S), y = (v) => h * (hi - v) / (hi - lo);
    ctx.fillStyle = "#6b7280"; ctx.font = "11px system-ui";
    ctx.fillText(hi.toFixed(1), 2, 11); ctx.fillText(lo.toFixed(1), 2, h - 3);
    ctx.fillText(`−${HISTORY_S} s`, 60, h - 3); ctx.fillText("now", w - 24, h - 3);
    if (lo < 0 && hi > 0) {  // the zero line
      ctx.fillRect(0, y(0), w, 0.5);
    }
    SIDES.forEach(([side], s) => {
      const pts = series[s], color = side === "l" ? "#1f77b4" : "#e8741a";
      if (!pts.length) return;
      ctx.beginPath();  // the ± std band
      pts.forEach((p, k) => (k ? ctx.lineTo : ctx.moveTo).call(ctx, x(p.t), y(p.mu + p.sd)));
      for (let k = pts.length - 1; k >= 0; k--) ctx.lineTo(x(pts[k].t), y(pts[k].mu - pts[k].sd));
      ctx.closePath(); ctx.globalAlpha = 0.18; ctx.fillStyle = color; ctx.fill();
      ctx.globalAlpha = 1; ctx.beginPath();  // the mean
      pts.forEach((p, k) => (k ? ctx.lineTo : ctx.moveTo).call(ctx, x(p.t), y(p.mu)));
      ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.stroke();
    });
  }
  requestAnimationFrame(draw);
}

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  let heartbeat = null;
  ws.onopen = () => {
    $("connection").textContent = "live"; $("connection").className = "badge";
    heartbeat = setInterval(() => ws.send("alive"), 1000);  // the server's dead-man check
  };
  ws.onmessage = (event) => onState(JSON.parse(event.data));
  ws.onclose = () => {
    clearInterval(heartbeat);
    $("connection").textContent = "disconnected";
    $("connection").className = "badge off";
    setTimeout(connect, 1000);
  };
}

async function start() {
  const response = await fetch("/api/config");
  if (response.status === 401) { location.replace("/"); return; }
  CONFIG = await response.json();
  buildPage();
  refreshChanges();
  connect();
  requestAnimationFrame(draw);
}

start();
