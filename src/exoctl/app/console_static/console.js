// exoctl console: the session live, from the console server's WebSocket (/ws).
// Every number on the page is the daemon's; the page only asks.
"use strict";

const $ = (id) => document.getElementById(id);
const KEYS = ["admittance.kd", "admittance.bd", "admittance.md", "gait.speed", "gait.speed_kmh", "gait.amplitude"];
const COLORS = { qd: "#8a8f9c", qr: "#1f6fb2", q: "#c8102e", hip: "#1f6fb2", knee: "#c77700" };
let historyS = 10;
let shownRobot = "";
let ws = null;
let reqId = 0;
let lastMode = null;
let params = {};
const pending = new Map();

// -- plots ------------------------------------------------------------------------------------
// One plot per joint (q_d, q_r, q) and one of every joint's estimate, built for the robot's
// joints (hip, knee; or left_hip ... right_knee); a sample is [t, q_d×n, q_r×n, q×n, τ̂×n, mode].
const PALETTE = ["#1f6fb2", "#c77700", "#2a9d5b", "#8e44ad"];
let joints = [];
const data = { t: [], tau: [] };  // and data[joint] = [q_d, q_r, q]
const truth = { t: [], v: [] };
let plots = {};
let withTruth = true;
const title = (j) => j.replace(/_/g, " ").replace(/^./, (c) => c.toUpperCase());

function makePlot(el, series, yLabel) {
  const width = el.clientWidth || 800;
  return new uPlot({
    width, height: joints.length > 2 ? 140 : 190, scales: { x: { time: false } },
    axes: [{ label: "t (s)" }, { label: yLabel }],
    legend: { live: false },
    series: [{}, ...series.map(([label, stroke, dash]) => ({ label, stroke, width: 2, dash, spanGaps: false }))],
  }, [[], ...series.map(() => [])], el);
}

function buildJoints(names) {
  if (!names || names.join() === joints.join()) return;
  for (const j of joints) delete data[j];
  joints = names.slice();
  for (const p of Object.values(plots)) p.destroy();
  plots = {};
  const box = $("joint-plots");
  box.textContent = "";
  for (const [k, j] of joints.entries()) {
    const head = document.createElement("div");
    head.className = "plot-title";
    head.textContent = k === 0 ? `${title(j)} (rad): gait q_d, reference q_r, measured q` : `${title(j)} (rad)`;
    const el = document.createElement("div");
    el.id = "plot-" + j;
    el.className = "plot";
    box.append(head, el);
    data[j] = [[], [], []];
    plots[j] = makePlot(el, [["q_d", COLORS.qd, [6, 4]], ["q_r", COLORS.qr], ["q", COLORS.q]], "rad");
  }
  const n = joints.length;
  withTruth = n <= 2;  // one emulator publishes its truth; a robot of several legs has several
  data.tau = Array.from({ length: withTruth ? 2 * n : n }, () => []);
  plots.tau = makePlot($("plot-tau"), [
    ...joints.map((j, k) => ["τ̂ " + j, PALETTE[k % PALETTE.length]]),
    ...(withTruth ? joints.map((j, k) => ["τ " + j + " (true)", PALETTE[k % PALETTE.length], [3, 3]]) : []),
  ], "N·m");
  const facts = $("motors");
  facts.textContent = "";
  for (const j of joints) {
    const dt = document.createElement("dt");
    dt.textContent = title(j) + " motor";
    const dd = document.createElement("dd");
    dd.id = "motor-" + j;
    dd.textContent = "—";
    facts.append(dt, dd);
  }
  data.t.length = 0;
  truth.t.length = 0;
  truth.v = Array.from({ length: n }, () => []);
}
buildJoints(["hip", "knee"]);
window.addEventListener("resize", () => {
  for (const [id, p] of Object.entries(plots)) p.setSize({ width: $("plot-" + id).clientWidth, height: p.height });
});

function truthAt(t) {  // the true torque nearest in time (it comes at its own rate)
  const ts = truth.t;
  const none = joints.map(() => null);
  if (!ts.length || t < ts[0] - 0.05 || t > ts[ts.length - 1] + 0.05) return none;
  let lo = 0, hi = ts.length - 1;
  while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (ts[mid] <= t) lo = mid; else hi = mid; }
  const k = Math.abs(ts[lo] - t) <= Math.abs(ts[hi] - t) ? lo : hi;
  return truth.v.map((v) => v[k]);
}

function addTruth(rows) {
  for (const r of rows || []) {
    if (r.length !== joints.length + 1) continue;  // one emulator's truth for a robot of several legs
    if (truth.t.length && r[0] <= truth.t[truth.t.length - 1]) continue;
    truth.t.push(r[0]);
    truth.v.forEach((v, j) => v.push(r[1 + j]));
  }
  while (truth.t.length && truth.t[0] < truth.t[truth.t.length - 1] - historyS - 1) {
    truth.t.shift();
    for (const v of truth.v) v.shift();
  }
}

function series() {
  return [...joints.flatMap((j) => data[j]), ...data.tau];
}

function addPoints(rows) {
  const n = joints.length;
  for (const p of rows || []) {
    if (p.length !== 4 * n + 2) continue;  // a sample of another robot's joints (before its status came)
    if (data.t.length && p[0] < data.t[data.t.length - 1]) clearPlots();  // a restarted daemon's clock
    data.t.push(p[0]);
    joints.forEach((j, k) => {
      data[j][0].push(p[1 + k]); data[j][1].push(p[1 + n + k]); data[j][2].push(p[1 + 2 * n + k]);
    });
    const tr = truthAt(p[0]);
    for (let k = 0; k < n; k++) {
      data.tau[k].push(p[1 + 3 * n + k]);
      if (withTruth) data.tau[n + k].push(tr[k]);
    }
  }
  const tEnd = data.t.length ? data.t[data.t.length - 1] : 0;
  let cut = 0;
  while (cut < data.t.length && data.t[cut] < tEnd - historyS) cut++;
  if (cut) {
    data.t.splice(0, cut);
    for (const s of series()) s.splice(0, cut);
  }
}

function clearPlots() {
  data.t.length = 0;
  for (const s of series()) s.length = 0;
}

function redraw() {
  for (const j of joints) plots[j].setData([data.t, ...data[j]]);
  plots.tau.setData([data.t, ...data.tau]);
}

// -- status, events, parameters ---------------------------------------------------------------
const fmt = (v, d = 2) => (typeof v === "number" && isFinite(v) ? v.toFixed(d) : "—");

function showLink(reachable) {
  const el = $("link");
  el.textContent = reachable ? "daemon live" : "DAEMON UNREACHABLE — reconnecting…";
  el.className = reachable ? "link" : "link down";
  el.dataset.state = reachable ? "live" : "unreachable";
  if (!reachable) setMode(null);
}

function setMode(mode) {
  const el = $("mode");
  el.textContent = mode || "unreachable";
  el.className = "mode " + (mode || "unreachable");
  el.dataset.mode = mode || "unreachable";
  const walking = mode === "active" || mode === "passive";
  $("start-active").disabled = $("start-passive").disabled = !(mode === "idle");
  $("stop").disabled = !(walking || mode === "stopping" || mode === "holding");
  $("reset").disabled = !(mode === "fault" || mode === "estop" || mode === "idle");
}

function showStatus(st) {
  if (!st) return;
  if (st.mode !== lastMode) { lastMode = st.mode; }
  setMode(st.mode);
  $("robot").textContent = "robot " + (st.robot || "") + (st.note ? " · " + st.note : "");
  const f = $("fault");
  if (st.fault && (st.mode === "fault" || st.mode === "estop")) {
    f.hidden = false;
    f.textContent = (st.mode === "estop" ? "E-STOP: " : "FAULT: ") + (st.fault.cause || st.fault.kind || "");
  } else {
    f.hidden = true;
  }
  const loop = st.loop || {};
  const lat = loop.lateness_us || {};
  $("loop").textContent = `late p99 ${fmt(lat.p99, 0)} µs, max ${fmt(lat.max, 0)} µs; ` +
    `overruns ${loop.overruns ?? "—"} of ${loop.cycles ?? "—"}`;
  buildJoints(st.joints);
  for (const joint of joints) {
    const m = (st.motors || {})[joint] || {};
    const temp = m.temperature_c == null ? "—" : m.temperature_c + " °C";
    const err = m.error ? `error ${m.error}` : "no error";
    const mm = m.motor_mode === false ? ", OUT of motor mode" : "";
    const hot = {warm: " (warm)", derating: " (HOT: torque derated)", hot: " (TOO HOT: stopping)"}[m.thermal] || "";
    $("motor-" + joint).textContent = `${temp}${hot}, ${err}${mm}`;
  }
  if (st.params) showParams(st.params);
  showSession(st.session);
}

// -- biofeedback: the patient's work per stride, from the daemon's status ----------------------
const BAR_PX = 45;  // a bar's height at the largest |work| shown, above or below the zero line

function showSession(se) {
  const now = $("stride-now");
  const bars = $("stride-bars");
  if (!se || !(se.walking || (se.strides || []).length)) {
    now.textContent = se && se.last_session
      ? `last session (${se.last_session.patient || "no patient"}): ${se.last_session.steps} steps, work ` +
        (se.last_session.participation_j || []).map((w) => fmt(w, 2)).join(" / ") + " J"
      : "no session under way";
    bars.textContent = "";
    $("steps").textContent = "—";
    return;
  }
  $("steps").textContent = String(se.steps);
  const cur = (se.current || []).filter((c) => c.stride != null);
  now.textContent = (se.patient ? `patient ${se.patient} · ` : "") + (cur.length
    ? cur.map((c) => `stride ${c.stride}${c.counts ? "" : " (not whole)"} so far: ` +
        (c.work_j || []).map((w) => fmt(w, 2)).join(" / ") + " J").join(" · ")
    : "off the gait");
  const strides = (se.strides || []).slice(-12);
  const scale = Math.max(0.5, ...strides.flatMap((s) => (s.work_j || []).map((w) => Math.abs(w) || 0)));
  bars.textContent = "";
  for (const s of strides) {
    const group = document.createElement("div");
    group.className = "stride";
    group.dataset.stride = `${s.leg}-${s.index}`;
    for (const [k, w] of (s.work_j || []).entries()) {
      const bar = document.createElement("div");
      const h = Math.max(1, Math.round(BAR_PX * Math.min(1, Math.abs(w) / scale)));
      bar.className = "bar " + (w >= 0 ? "drove" : "resisted");
      bar.style.height = h + "px";
      bar.style.marginTop = (w >= 0 ? BAR_PX - h : BAR_PX) + "px";
      bar.style.background = PALETTE[k % PALETTE.length];
      bar.title = `${s.leg} stride ${s.index}: ${fmt(w, 2)} J`;
      bar.dataset.work = String(w);
      group.append(bar);
    }
    const label = document.createElement("span");
    label.textContent = `${strides.length > 1 && joints.length > 2 ? s.leg + " " : ""}#${s.index}: ` +
      (s.work_j || []).map((w) => (w >= 0 ? "+" : "") + fmt(w, 2)).join(" / ");
    group.append(label);
    bars.append(group);
  }
}

function showParams(p) {
  params = p;
  for (const tr of document.querySelectorAll("#params tr[data-key]")) {
    // the speed row of the gait the daemon walks (its kind is the config's; the other would not act)
    if (tr.dataset.gait) tr.hidden = tr.dataset.gait !== (p["gait.kind"] || "paper");
    const v = p[tr.dataset.key];
    for (const input of tr.querySelectorAll("input")) {
      if (input.classList.contains("edited") || document.activeElement === input) continue;
      const j = input.dataset.j;
      const x = j === undefined ? v : (v || [])[Number(j)];
      input.value = typeof x === "number" ? String(+x.toFixed(4)) : "";
    }
  }
}

function addEvents(list) {
  const ol = $("events");
  for (const e of list || []) {
    const li = document.createElement("li");
    const when = new Date(e.stamp_ns / 1e6);
    li.className = e.level >= 4 ? "err" : e.level === 3 ? "warn" : "";
    const t = document.createElement("time");
    t.textContent = when.toLocaleTimeString();
    li.append(t, document.createTextNode(e.message));
    ol.prepend(li);
  }
  while (ol.children.length > 200) ol.lastChild.remove();
}

// -- requests ---------------------------------------------------------------------------------
function send(req) {
  return new Promise((resolve) => {
    if (!ws || ws.readyState !== WebSocket.OPEN) {
      resolve({ ok: false, error: "not connected to the console server" });
      return;
    }
    req.id = ++reqId;
    pending.set(req.id, resolve);
    ws.send(JSON.stringify(req));
  });
}

function say(r, what) {
  const el = $("reply");
  el.textContent = r.ok ? `${what}: ok` + (r.mode ? `, mode ${r.mode}` : "") : `${what} refused: ${r.error}`;
  el.className = r.ok ? "reply" : "reply bad";
}

function estop() {
  window.estopPressedMs = Date.now();  // for the tests: press to the loop's transition
  send({ type: "cmd", cmd: "estop" }).then((r) => say(r, "E-stop"));
}
$("estop").addEventListener("pointerdown", (ev) => { ev.preventDefault(); estop(); });  // first press: down, not up
$("estop").addEventListener("keydown", (ev) => {
  if (ev.key === "Enter" || ev.key === " ") { ev.preventDefault(); estop(); }
});
$("estop").addEventListener("click", (ev) => { if (ev.detail === 0) estop(); });  // assistive tech: click only
document.addEventListener("keydown", (ev) => {
  if (ev.key === "Escape") { ev.preventDefault(); estop(); }
});
function start(mode) {
  const req = { type: "cmd", cmd: "start", mode };
  const patient = $("patient").value.trim();
  if (patient) req.patient = patient;  // checked by the console server and by the daemon
  send(req).then((r) => say(r, "Start"));
}
$("start-active").onclick = () => start("active");
$("start-passive").onclick = () => start("passive");
$("stop").onclick = () => send({ type: "cmd", cmd: "stop" }).then((r) => say(r, "Stop"));
$("reset").onclick = () => {
  if (window.confirm("Reset: clear the fault or e-stop and go back to idle?")) {
    send({ type: "cmd", cmd: "reset" }).then((r) => say(r, "Reset"));
  }
};

for (const input of document.querySelectorAll("#params input")) {
  input.addEventListener("input", () => input.classList.add("edited"));
}
$("revert").onclick = () => {
  for (const input of document.querySelectorAll("#params input")) input.classList.remove("edited");
  for (const tr of document.querySelectorAll("#params tr")) tr.classList.remove("refused");
  $("param-error").textContent = "";
  showParams(params);
};
$("param-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const changes = {};
  for (const tr of document.querySelectorAll("#params tr[data-key]")) {
    const inputs = [...tr.querySelectorAll("input")];
    if (tr.hidden || !inputs.some((i) => i.classList.contains("edited"))) continue;
    const vals = inputs.map((i) => Number(i.value.trim()));
    if (inputs.some((i) => i.value.trim() === "")) {
      changes[tr.dataset.key] = inputs.length > 1 ? inputs.map((i) => i.value) : inputs[0].value;
    } else {
      changes[tr.dataset.key] = inputs.length > 1 ? vals : vals[0];
    }
  }
  for (const tr of document.querySelectorAll("#params tr")) tr.classList.remove("refused");
  if (!Object.keys(changes).length) { $("param-error").textContent = "nothing edited"; return; }
  const r = await send({ type: "set", changes });
  if (r.ok) {
    $("param-error").textContent = "";
    for (const input of document.querySelectorAll("#params input")) input.classList.remove("edited");
    $("reply").textContent = "parameters applied: " + Object.keys(r.changed || {}).join(", ");
    $("reply").className = "reply";
  } else {
    $("param-error").textContent = "refused, nothing changed: " + r.error;
    const key = KEYS.find((k) => (r.error || "").startsWith(k));
    const row = key && document.querySelector(`#params tr[data-key="${key}"]`);
    if (row) row.classList.add("refused");
  }
});

// -- the connection ---------------------------------------------------------------------------
// The server opens its socket only with this launch's token (it printed the URL that carries it).
const TOKEN = new URLSearchParams(location.search).get("token") || "";
const ROBOT = new URLSearchParams(location.search).get("robot") || "";

// -- the fleet: a tile per robot the clinic's router knows (a console pointed at the router) ----------
function showFleet(tiles, shown) {
  const nav = $("fleet");
  if (!tiles) { nav.hidden = true; return; }
  nav.hidden = false;
  nav.textContent = "";
  for (const t of tiles) {
    const tile = document.createElement("div");
    const mode = t.alive ? (t.mode || "unreachable") : "gone";
    tile.className = "tile" + (t.robot === shown ? " shown" : "");
    tile.dataset.robot = t.robot;
    tile.dataset.mode = mode;
    const link = document.createElement("a");
    link.href = `?token=${encodeURIComponent(TOKEN)}&robot=${encodeURIComponent(t.robot)}`;
    link.textContent = t.robot;
    const m = document.createElement("span");
    m.className = "mode " + (t.alive ? mode : "unreachable");
    m.textContent = mode;
    tile.append(link, m);
    if (t.fault) {
      const f = document.createElement("span");
      f.className = "tile-fault";
      f.textContent = t.fault;
      tile.append(f);
    }
    if (t.alive) {
      const b = document.createElement("button");
      b.className = "tile-estop";
      b.textContent = "E-STOP";
      b.title = `E-stop ${t.robot}: torque off at once`;
      b.addEventListener("pointerdown", (ev) => {
        ev.preventDefault();
        send({ type: "cmd", cmd: "estop", robot: t.robot }).then((r) => say(r, `E-stop ${t.robot}`));
      });
      b.addEventListener("click", (ev) => {
        if (ev.detail === 0) send({ type: "cmd", cmd: "estop", robot: t.robot }).then((r) => say(r, `E-stop ${t.robot}`));
      });
      tile.append(b);
    }
    nav.append(tile);
  }
}

function connect() {
  const robot = ROBOT ? `&robot=${encodeURIComponent(ROBOT)}` : "";
  ws = new WebSocket(`ws://${location.host}/ws?token=${encodeURIComponent(TOKEN)}${robot}`);
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "hello") {
      historyS = m.history_s || 10;
      buildJoints(m.joints);
      clearPlots();
      addTruth(m.truth); addPoints(m.points); addEvents(m.events);
      showLink(m.reachable); showStatus(m.status);
      $("walked").textContent = `${fmt(m.walked_s, 0)} s`;
      shownRobot = m.robot;
      showFleet(m.fleet, m.robot);
    } else if (m.type === "update") {
      if (m.fleet) showFleet(m.fleet, shownRobot);
      addTruth(m.truth); addPoints(m.points);
      if (m.status) showStatus(m.status);
      addEvents(m.events);
      showLink(m.reachable);
      if (m.reachable && m.status === undefined && lastMode) setMode(lastMode);
      $("walked").textContent = `${fmt(m.walked_s, 0)} s`;
    } else if (m.type === "reply") {
      const resolve = pending.get(m.id);
      pending.delete(m.id);
      if (resolve) resolve(m);
    }
  };
  ws.onclose = () => {
    showLink(false);
    $("link").textContent = "CONSOLE SERVER UNREACHABLE — reconnecting…";
    for (const resolve of pending.values()) resolve({ ok: false, error: "connection lost" });
    pending.clear();
    setTimeout(connect, 1000);
  };
}

setMode(null);
connect();
(function frame() { redraw(); requestAnimationFrame(frame); })();
