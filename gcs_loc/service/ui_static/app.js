// gcs-loc operator's map (docs/contracts.md §4.7). Plain JavaScript over the vendored Leaflet:
// no build step, no network beyond this server (tiles only when --ui-tiles is given).
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";
let token = TOKEN;
let S = null;               // the static part of /api/state
let map = null;
const drones = {};          // sysid -> {marker, label, trail}
const layers = {};
const series = [];          // [{t_s, err_m, crlb_rmse_m}]
let ended = false;
let lastSnap = null;        // the tick drawn last (for tools and tests that read the page)

function $(id) { return document.getElementById(id); }
function fmt(v, unit, digits) {
  return (v === null || v === undefined || !isFinite(v)) ? "—" : v.toFixed(digits ?? 0) + (unit ? " " + unit : "");
}
function withToken(path) {
  return token ? path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(token) : path;
}
async function api(path, body) {
  const opts = {headers: {}};
  if (token) opts.headers["Authorization"] = "Bearer " + token;
  if (body !== undefined) {
    opts.method = "POST";
    opts.headers["Content-Type"] = "application/json";
    opts.body = JSON.stringify(body);
  }
  return fetch(path, opts);
}

// ------------------------------------------------------------------ frame helpers
function toLocal(lat, lon) {
  return [(lon - S.origin.lon_deg) * S.m_per_deg_lon, (lat - S.origin.lat_deg) * S.m_per_deg_lat];
}
function toLatLon(x, y) {
  return [S.origin.lat_deg + y / S.m_per_deg_lat, S.origin.lon_deg + x / S.m_per_deg_lon];
}
function valid(ll) { return Array.isArray(ll) && ll[0] !== null && ll[1] !== null; }

// ------------------------------------------------------------------ the map
function initMap() {
  map = L.map("map", {zoomSnap: 0.25, attributionControl: !!S.tiles});
  if (S.tiles) {
    L.tileLayer(S.tiles, {maxZoom: 20, attribution: "tiles: operator's source"}).addTo(map);
  } else {
    layers.grid = L.layerGroup().addTo(map);
    map.on("zoomend moveend", drawGrid);
  }
  map.on("dragstart", () => { follow = false; });
  map.getContainer().addEventListener("wheel", () => { follow = false; }, {passive: true});
  map.getContainer().querySelectorAll(".leaflet-control-zoom a").forEach((a) =>
    a.addEventListener("click", () => { follow = false; }));
  L.control.scale({metric: true, imperial: false, maxWidth: 200}).addTo(map);
  map.on("mousemove", (e) => {
    const [x, y] = toLocal(e.latlng.lat, e.latlng.lng);
    $("cursor").textContent = `lat ${e.latlng.lat.toFixed(6)}  lon ${e.latlng.lng.toFixed(6)}` +
      `  (local ${x.toFixed(0)} m E, ${y.toFixed(0)} m N)`;
  });
  // the view first (layers with permanent labels need one): the geofence, or 1 km around
  const bounds = L.latLngBounds([toLatLon(-500, -500), toLatLon(500, 500)]);
  if (S.geofence) S.geofence.forEach((p) => bounds.extend(p));
  map.fitBounds(bounds, {padding: [10, 10]});
  if (S.geofence) {
    L.polygon(S.geofence, {color: "#000", weight: 2, fill: false, dashArray: "6 4"})
      .bindTooltip("geofence").addTo(map);
  }
  S.obstacles.forEach((o) => {
    L.polygon(o.ring, {color: "#6d4c41", weight: 1, fillOpacity: 0.35})
      .bindTooltip(`${o.label} (r ${o.radius_m.toFixed(0)} m)`, {permanent: true, direction: "center",
        className: "grid-label"}).addTo(map);
  });
  layers.links = L.layerGroup().addTo(map);
  layers.plan = L.layerGroup().addTo(map);
  layers.modes = L.layerGroup().addTo(map);
  layers.estTrack = L.polyline([], {color: "#d81b60", weight: 2, opacity: 0.7}).addTo(map);
  layers.trueTrack = L.polyline([], {color: "#2e7d32", weight: 2, dashArray: "4 4"}).addTo(map);
  layers.ellipse = L.polygon([], {color: "#d81b60", weight: 2, fillOpacity: 0.12}).addTo(map);
  // the emitter's predicted path over the horizon (the predictor's samples' mean per step,
  // from the estimate on) and the 95 % ellipse of the samples at the horizon's end
  layers.predicted = L.polyline([], {color: "#7b1fa2", weight: 2.5, dashArray: "8 6",
    className: "predicted"}).bindTooltip("predicted emitter path over the horizon").addTo(map);
  layers.predictedRing = L.polygon([], {color: "#7b1fa2", weight: 1, dashArray: "2 4",
    fillOpacity: 0.05, className: "predicted-ring"})
    .bindTooltip("95 % of the predicted samples at the horizon's end").addTo(map);
  layers.est = null;
  layers.truth = null;
}

function drawGrid() {
  if (!layers.grid) return;
  layers.grid.clearLayers();
  const b = map.getBounds();
  const [x0, y0] = toLocal(b.getSouth(), b.getWest());
  const [x1, y1] = toLocal(b.getNorth(), b.getEast());
  const span = Math.max(x1 - x0, y1 - y0);
  const steps = [10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000];
  const step = steps.find((s) => span / s <= 12) || 20000;
  const style = {color: "#bbb", weight: 1, interactive: false};
  for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
    L.polyline([toLatLon(x, y0), toLatLon(x, y1)], x === 0 ? {...style, color: "#888"} : style)
      .addTo(layers.grid);
    L.marker(toLatLon(x, y1), {icon: L.divIcon({className: "grid-label", html: `${x} m`,
      iconAnchor: [-2, -2]}), interactive: false}).addTo(layers.grid);
  }
  for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
    L.polyline([toLatLon(x0, y), toLatLon(x1, y)], y === 0 ? {...style, color: "#888"} : style)
      .addTo(layers.grid);
    L.marker(toLatLon(x0, y), {icon: L.divIcon({className: "grid-label", html: `${y} m`,
      iconAnchor: [-2, 12]}), interactive: false}).addTo(layers.grid);
  }
}

function droneIcon(d) {
  const color = d.lost ? "#9e9e9e" : (d.in_plan ? "#1565c0" : "#fb8c00");
  const rot = d.heading_deg === null ? 0 : d.heading_deg;
  const shape = d.heading_deg === null
    ? `<circle cx="0" cy="0" r="6" fill="${color}" stroke="#fff" stroke-width="1.5"/>`
    : `<path d="M0,-10 L7,8 L0,4 L-7,8 Z" fill="${color}" stroke="#fff" stroke-width="1.5"
         transform="rotate(${rot})"/>`;
  return L.divIcon({className: "drone-icon",
    html: `<svg class="drone-marker" data-sysid="${d.sysid}" width="24" height="24"
      viewBox="-12 -12 24 24">${shape}</svg>`, iconSize: [24, 24], iconAnchor: [12, 12]});
}

function drawDrones(snap) {
  snap.drones.forEach((d) => {
    if (d.lat_deg === null || d.lon_deg === null) return;
    const ll = [d.lat_deg, d.lon_deg];
    let e = drones[d.sysid];
    if (!e) {
      e = drones[d.sysid] = {
        trail: L.polyline([], {color: "#1565c0", weight: 1.5, opacity: 0.6}).addTo(map),
        marker: L.marker(ll, {icon: droneIcon(d), zIndexOffset: 1000}).addTo(map),
      };
      e.marker.bindTooltip(d.id, {permanent: true, direction: "right", offset: [10, 0],
        className: "drone-label"});
    }
    e.marker.setLatLng(ll);
    e.marker.setIcon(droneIcon(d));
    e.trail.addLatLng(ll);
  });
  layers.links.clearLayers();
  snap.links.forEach(([i, j]) => {
    const a = snap.drones[i], b = snap.drones[j];
    L.polyline([[a.lat_deg, a.lon_deg], [b.lat_deg, b.lon_deg]],
      {color: "#90a4ae", weight: 1, dashArray: "2 4", interactive: false}).addTo(layers.links);
  });
}

function drawEstimate(snap) {
  if (valid(snap.est)) {
    if (!layers.est) {
      layers.est = L.circleMarker(snap.est, {radius: 6, color: "#fff", weight: 2, fillColor: "#d81b60",
        fillOpacity: 1, className: "estimate"}).bindTooltip("emitter estimate").addTo(map);
    }
    layers.est.setLatLng(snap.est);
    layers.estTrack.addLatLng(snap.est);
  }
  layers.ellipse.setLatLngs(snap.ellipse_ring || []);
  if (valid(snap.true)) {
    if (!layers.truth) {
      layers.truth = L.circleMarker(snap.true, {radius: 5, color: "#2e7d32", weight: 2,
        fillColor: "#a5d6a7", fillOpacity: 1}).bindTooltip("emitter (truth)").addTo(map);
    }
    layers.truth.setLatLng(snap.true);
    layers.trueTrack.addLatLng(snap.true);
  }
  // a tick without a prediction (not planned, held, no fix yet) leaves none on the map
  const pred = (snap.predicted || []).filter(valid);
  layers.predicted.setLatLngs(pred.length && valid(snap.est) ? [snap.est, ...pred] : pred);
  layers.predictedRing.setLatLngs(pred.length ? (snap.predicted_ring || []) : []);
  layers.plan.clearLayers();
  if (snap.plan) {
    snap.plan.forEach((steps, i) => {
      const d = snap.drones[i];
      const path = (d && d.lat_deg !== null) ? [[d.lat_deg, d.lon_deg], ...steps] : steps;
      L.polyline(path.filter(valid), {color: "#fb8c00", weight: 2, dashArray: "5 5",
        interactive: false}).addTo(layers.plan);
    });
  }
  layers.modes.clearLayers();
  (snap.modes || []).forEach((m) => {
    if (valid(m.at)) {
      L.circleMarker(m.at, {radius: 2 + 6 * m.weight, color: "#ad1457", weight: 1, fillOpacity: 0.3})
        .bindTooltip(`posterior mode, weight ${m.weight.toFixed(2)}`).addTo(layers.modes);
    }
  });
}

// ------------------------------------------------------------------ panels
function drawHeader(snap) {
  $("tick").textContent = `tick ${snap.tick}/${snap.ticks ?? "?"}  t = ${fmt(snap.t_s, "s")}`;
  $("est").textContent = valid(snap.est)
    ? `estimate ${snap.est[0].toFixed(6)}, ${snap.est[1].toFixed(6)}` +
      (snap.ellipse95 ? ` (95 % ${snap.ellipse95.semi_major_m.toFixed(0)} × ${snap.ellipse95.semi_minor_m.toFixed(0)} m)` : "")
    : "estimate —";
  $("err").textContent = `error ${fmt(snap.err_m, "m", 1)}`;
  $("bound").textContent = `√tr CRLB ${fmt(snap.crlb_rmse_m, "m", 1)}`;
  if (!ended) $("status").textContent = snap.held ? "HELD by the operator" : "flying";
}

function drawTable(snap) {
  const body = $("drones").querySelector("tbody");
  body.innerHTML = "";
  snap.drones.forEach((d) => {
    const tr = document.createElement("tr");
    tr.dataset.sysid = d.sysid;
    const cells = [
      `${d.id} (${d.sysid})`, d.mode.replace(/ \(\d+\)$/, ""), d.armed === null ? "—" : (d.armed ? "armed" : "disarmed"),
      d.battery_pct === null ? "—" : d.battery_pct + " %",
      d.lost ? "LOST" : fmt(d.link_age_s, "s", 1), fmt(d.relative_alt_m, "m"), fmt(d.speed_mps, "m/s", 1),
    ];
    cells.forEach((c, k) => {
      const td = document.createElement("td");
      td.textContent = c;
      if (k === 4 && d.lost) td.className = "bad";
      tr.appendChild(td);
    });
    const td = document.createElement("td");
    const b = document.createElement("button");
    b.textContent = "Return";
    b.className = "btn-return";
    b.disabled = ended || !d.in_plan || S.replay;
    b.title = d.in_plan ? "RTL this drone; it leaves the plan" : "not in the plan";
    b.onclick = () => ask(`Send ${d.id} (sysid ${d.sysid}) home (RTL)? It leaves the plan; the ` +
      `other drones fly on.`, {command: "return", sysid: d.sysid});
    td.appendChild(b);
    tr.appendChild(td);
    body.appendChild(tr);
  });
}

function drawTimeline() {
  const c = $("timeline"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const pts = series.filter((p) => isFinite(p.t_s));
  if (pts.length === 0) return;
  const vals = pts.flatMap((p) => [p.err_m, p.crlb_rmse_m]).filter((v) => v !== null && isFinite(v));
  const ymax = Math.max(1, ...vals) * 1.1;
  const t0 = pts[0].t_s, t1 = Math.max(pts[pts.length - 1].t_s, t0 + 1);
  const L0 = 34, B = c.height - 16;
  const X = (t) => L0 + (t - t0) / (t1 - t0) * (c.width - L0 - 6);
  const Y = (v) => B - v / ymax * (B - 6);
  g.strokeStyle = "#999"; g.fillStyle = "#555"; g.font = "10px sans-serif";
  g.beginPath(); g.moveTo(L0, 4); g.lineTo(L0, B); g.lineTo(c.width - 4, B); g.stroke();
  g.fillText(ymax.toFixed(0), 2, 12); g.fillText("0", 20, B);
  g.fillText(`t ${t0.toFixed(0)}–${t1.toFixed(0)} s`, L0 + 4, c.height - 3);
  [["err_m", "#d81b60", "error"], ["crlb_rmse_m", "#1565c0", "√tr CRLB"]].forEach(([k, col, name], n) => {
    g.strokeStyle = col; g.lineWidth = 1.5; g.beginPath();
    let on = false;
    pts.forEach((p) => {
      const v = p[k];
      if (v === null || !isFinite(v)) { on = false; return; }
      if (on) g.lineTo(X(p.t_s), Y(v)); else g.moveTo(X(p.t_s), Y(v));
      on = true;
    });
    g.stroke();
    g.fillStyle = col; g.fillText(name, c.width - 70, 14 + 12 * n);
  });
}

const seenSafety = new Set();
function addEvent(text, cls) {
  const li = document.createElement("li");
  li.textContent = text;
  if (cls) li.className = cls;
  const ol = $("events");
  ol.appendChild(li);
  while (ol.children.length > 300) ol.removeChild(ol.firstChild);
  ol.scrollTop = ol.scrollHeight;
}
function onSay(m) {
  addEvent(`${m.wall_utc.slice(11, 19)}  ${m.text}`, m.text.startsWith("operator:") ? "operator" : "");
}
function onSafety(snap) {
  (snap.safety_events || []).forEach((e) => {
    const key = `${e.t_s}|${e.sysid}|${e.kind}`;
    if (seenSafety.has(key)) return;
    seenSafety.add(key);
    addEvent(`t ${fmt(e.t_s, "s")}  SAFETY ${e.kind}: ${e.text}`, "safety");
  });
}

let follow = true;  // the view follows the swarm until the operator drags or zooms the map
function frameSwarm(snap) {
  // the drones, the estimate and the truth in view
  const pts = snap.drones.filter((d) => d.lat_deg !== null).map((d) => [d.lat_deg, d.lon_deg]);
  [snap.est, snap.true].forEach((p) => { if (valid(p)) pts.push(p); });
  if (snap.ellipse95 && snap.ellipse95.semi_major_m < 3000) {
    snap.ellipse_ring.forEach((p) => { if (valid(p)) pts.push(p); });
  }
  if (pts.length === 0) return;
  const b = L.latLngBounds(pts);
  const c = b.getCenter();
  b.extend(L.latLng(c.lat + 600 / S.m_per_deg_lat, c.lng + 600 / S.m_per_deg_lon));
  b.extend(L.latLng(c.lat - 600 / S.m_per_deg_lat, c.lng - 600 / S.m_per_deg_lon));
  map.fitBounds(b, {padding: [30, 30], animate: false});
}

function onTick(snap) {
  lastSnap = snap;
  if (follow) frameSwarm(snap);
  drawDrones(snap);
  drawEstimate(snap);
  if (S.replay) { // the slider follows the replay's ticks as they come
    const sl = $("slider");
    sl.max = snap.tick;
    sl.value = snap.tick;
    $("slider-at").textContent = `${snap.tick} (t = ${fmt(snap.t_s, "s")})`;
  }
  drawHeader(snap);
  drawTable(snap);
  onSafety(snap);
  series.push({t_s: snap.t_s, err_m: snap.err_m, crlb_rmse_m: snap.crlb_rmse_m});
  drawTimeline();
  document.body.dataset.tick = snap.tick;
}

// ------------------------------------------------------------------ replay: the time slider
let history = [];
function resetTracks(upto) {
  // trails and tracks as they were at tick `upto` (from the history of every tick)
  const h = history.slice(0, upto);
  layers.estTrack.setLatLngs(h.map((e) => e.est).filter(valid));
  layers.trueTrack.setLatLngs(h.map((e) => e.true).filter(valid));
  Object.entries(drones).forEach(([sysid, e]) => {
    const k = S.vehicles.findIndex((v) => String(v.sysid) === sysid);
    e.trail.setLatLngs(h.map((t) => t.uav[k]).filter(valid));
  });
  series.length = 0;
  h.forEach((e) => series.push({t_s: e.t_s, err_m: e.err_m, crlb_rmse_m: e.crlb_rmse_m}));
}
async function showTick(n) {
  const r = await api(`api/ticks/${n}`);
  if (r.status !== 200) return;
  const snap = await r.json();
  const hist = await (await api("api/track")).json();
  history = hist;
  resetTracks(n - 1);   // onTick below adds tick n itself
  onTick(snap);
  $("slider").max = history.length;
  $("slider").value = n;
}
function initSlider(n) {
  $("replay").hidden = false;
  document.querySelectorAll("button.ctl").forEach((b) => { b.hidden = true; });
  const sl = $("slider");
  sl.max = Math.max(1, n);
  sl.value = Math.max(1, n);
  sl.addEventListener("input", () => showTick(Number(sl.value)));
}

function onEnd(fin) {
  ended = true;
  $("status").textContent = `run ended: ${fin.status}`;
  document.querySelectorAll("button.ctl, button.btn-return").forEach((b) => { b.disabled = true; });
}

// ------------------------------------------------------------------ controls
let pending = null;
function ask(text, body) {
  pending = body;
  $("confirm-text").textContent = text;
  $("confirm-token-row").hidden = !!token;
  $("confirm").hidden = false;
}
$("confirm-no").onclick = () => { pending = null; $("confirm").hidden = true; };
$("confirm-yes").onclick = async () => {
  const body = pending;
  pending = null;
  $("confirm").hidden = true;
  if (!body) return;
  if (!token && $("confirm-token").value) token = $("confirm-token").value;
  const r = await api("api/commands", body);
  if (r.status === 202) {
    addEvent(`sent: ${body.command}${body.sysid ? " sysid " + body.sysid : ""}`, "operator");
  } else {
    let why = r.statusText;
    try { why = (await r.json()).detail; } catch (e) { /* not JSON */ }
    addEvent(`refused (${r.status}): ${typeof why === "string" ? why : JSON.stringify(why)}`, "safety");
    if (r.status === 401) token = "";
  }
};
$("btn-abort").onclick = () => ask("ABORT the mission? Every drone returns to launch and lands.",
  {command: "abort"});
$("btn-hold").onclick = () => ask("Hold the swarm where it is until Resume?", {command: "hold"});
$("btn-resume").onclick = () => ask("Resume: the swarm flies the plan again from the next tick?",
  {command: "resume"});

// ------------------------------------------------------------------ start
async function start() {
  const r = await api("api/state");
  if (r.status === 401) {
    $("status").textContent = "this server needs a token: open the page as /?token=TOKEN";
    return;
  }
  const st = await r.json();
  S = st.static;
  $("title").textContent = `gcs-loc ${S.mission}${S.replay ? " (replay)" : ""}`;
  $("status").textContent = st.status;
  initMap();
  if (S.replay) initSlider(st.history.length);
  // the last history entry is the latest tick, drawn by onTick below
  (st.latest ? st.history.slice(0, -1) : st.history).forEach((h) => {
    if (valid(h.est)) layers.estTrack.addLatLng(h.est);
    if (valid(h.true)) layers.trueTrack.addLatLng(h.true);
    series.push({t_s: h.t_s, err_m: h.err_m, crlb_rmse_m: h.crlb_rmse_m});
  });
  st.messages.forEach(onSay);
  if (st.latest) onTick(st.latest);
  if (st.final) { onEnd(st.final); return; }
  const es = new EventSource(withToken("api/stream"));
  es.addEventListener("tick", (e) => onTick(JSON.parse(e.data)));
  es.addEventListener("say", (e) => onSay(JSON.parse(e.data)));
  es.addEventListener("end", (e) => { onEnd(JSON.parse(e.data)); es.close(); });
  es.onerror = () => { if (!ended) $("status").textContent = "connection lost: retrying…"; };
}
start();
