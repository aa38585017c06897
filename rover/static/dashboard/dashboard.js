// rover dashboard: reads the server-sent snapshots of /dashboard/events and draws them.
"use strict";

const HISTORY = 600;  // points kept per time plot
const SVG_NS = "http://www.w3.org/2000/svg";
const history = { t: [], speed: [], mapped: [] };
let worldSize = 200;
let updates = 0;

function byId(id) { return document.getElementById(id); }

function text(id, value) {
  const node = byId(id);
  if (node.textContent !== value) node.textContent = value;
}

function fixed(value, digits, unit = "") {
  return value === null || value === undefined ? "-" : value.toFixed(digits) + unit;
}

function setImage(id, uri) {
  const image = byId(id);
  if (uri && image.getAttribute("src") !== uri) image.setAttribute("src", uri);
}

// The overlay's x is the map's x [m]; its y runs down, the map's y (north) up.
function sy(y) { return worldSize - y; }

function circles(group, points, radius, classOf) {
  const node = byId(group);
  while (node.childElementCount > points.length) node.lastElementChild.remove();
  while (node.childElementCount < points.length) node.appendChild(document.createElementNS(SVG_NS, "circle"));
  points.forEach((p, i) => {
    const c = node.children[i];
    c.setAttribute("cx", p[0].toFixed(1));
    c.setAttribute("cy", sy(p[1]).toFixed(1));
    c.setAttribute("r", radius);
    c.setAttribute("class", classOf ? classOf(p) : "");
  });
}

function drawOverlay(s) {
  worldSize = s.world_size;
  byId("overlay").setAttribute("viewBox", `0 0 ${worldSize} ${worldSize}`);
  const points = s.path.map((p) => `${p[0].toFixed(1)},${sy(p[1]).toFixed(1)}`);
  if (points.length && s.x !== null) points.unshift(`${s.x.toFixed(1)},${sy(s.y).toFixed(1)}`);
  byId("path").setAttribute("points", points.join(" "));
  const goal = byId("goal");
  goal.setAttribute("cx", s.goal ? s.goal[0].toFixed(1) : -10);
  goal.setAttribute("cy", s.goal ? sy(s.goal[1]).toFixed(1) : -10);
  if (s.home) byId("home").setAttribute("transform", `translate(${s.home[0].toFixed(1)},${sy(s.home[1]).toFixed(1)})`);
  circles("rocks", s.rocks, 1.3);
  circles("samples", s.samples, 2.4, (p) => (p[2] ? "collected" : ""));
  if (s.x !== null) {
    byId("rover").setAttribute("transform",
      `translate(${s.x.toFixed(2)},${sy(s.y).toFixed(2)}) rotate(${(-s.yaw).toFixed(1)})`);
  }
}

function plot(id, times, values, low, high, colour) {
  const canvas = byId(id);
  const g = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height;
  g.clearRect(0, 0, w, h);
  g.strokeStyle = "#2c323d";
  g.beginPath();
  for (let i = 1; i < 4; i++) { g.moveTo(0, (h * i) / 4); g.lineTo(w, (h * i) / 4); }
  g.stroke();
  g.fillStyle = "#9aa0aa";
  g.font = "10px sans-serif";
  g.fillText(high.toFixed(0), 2, 10);
  g.fillText(low.toFixed(0), 2, h - 2);
  const kept = values.map((v, i) => [times[i], v]).filter((p) => p[1] !== null && p[1] !== undefined);
  if (kept.length < 2) return;
  const t0 = kept[0][0], t1 = Math.max(kept[kept.length - 1][0], t0 + 1e-6);
  g.strokeStyle = colour;
  g.lineWidth = 1.5;
  g.beginPath();
  kept.forEach(([t, v], i) => {
    const px = ((t - t0) / (t1 - t0)) * (w - 4) + 2;
    const py = h - 2 - ((Math.min(Math.max(v, low), high) - low) / (high - low)) * (h - 4);
    if (i === 0) g.moveTo(px, py); else g.lineTo(px, py);
  });
  g.stroke();
  g.fillStyle = "#9aa0aa";
  g.fillText(`${t0.toFixed(0)}-${t1.toFixed(0)} s`, w - 70, 10);
}

function remember(s) {
  const t = history.t;
  if (t.length && s.mission_time < t[t.length - 1]) { history.t = []; history.speed = []; history.mapped = []; }
  history.t.push(s.mission_time);
  history.speed.push(s.speed);
  history.mapped.push(s.mapped_pct === undefined ? null : s.mapped_pct);
  if (history.t.length > HISTORY) { history.t.shift(); history.speed.shift(); history.mapped.shift(); }
}

function show(s) {
  updates += 1;
  document.body.dataset.updates = String(updates);
  text("mode", s.mode);
  text("phase", s.phase || "");
  text("mission_time", fixed(s.mission_time, 1, " s"));
  text("fps", `${s.frames} / ${fixed(s.fps, 1)}`);
  text("position", s.x === null ? "-" : `${s.x.toFixed(1)}, ${s.y.toFixed(1)} m  ${s.yaw.toFixed(0)}°`);
  text("speed", fixed(s.speed, 2, " m/s"));
  text("throttle", fixed(s.throttle, 2));
  text("brake", fixed(s.brake, 2));
  text("steer", fixed(s.steer, 1, "°"));
  const total = s.samples_total === null ? "?" : s.samples_total;
  text("samples_located", `${s.samples_located} / ${total}`);
  text("samples_collected", `${s.samples_collected} / ${total}`);
  text("mapped", s.mapped_pct === undefined ? "no ground truth" : fixed(s.mapped_pct, 1, " %"));
  text("fidelity", s.fidelity_pct === undefined ? "no ground truth" : fixed(s.fidelity_pct, 1, " %"));
  setImage("camera", s.camera);
  setImage("vision", s.vision);
  setImage("map", s.map);
  drawOverlay(s);
  remember(s);
  plot("speed_plot", history.t, history.speed, 0, 5, "#2878ff");
  if (s.mapped_pct === undefined) text("map_plot_title", "mapped [%] (start rover drive with --ground-truth)");
  plot("map_plot", history.t, history.mapped, 0, 100, "#5fbf5f");
}

function connect() {
  const source = new EventSource("/dashboard/events");
  const badge = byId("connection");
  source.onopen = () => { badge.textContent = "live"; badge.className = "badge on"; };
  source.onerror = () => { badge.textContent = "reconnecting"; badge.className = "badge off"; };
  source.onmessage = (event) => show(JSON.parse(event.data));
}

connect();
