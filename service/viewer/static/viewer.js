/* PriorDrive map viewer: the store's layers in a bbox (GET /v1/elements) and the priors at a pose (GET /v1/priors).
 *
 * The local layer is listed with map=newest: each upload's newest map, what GET /v1/priors serves (its newest
 * cloud-optimized map where a reencode job made one, else the vehicle's raw map); every local feature says which
 * (properties version / producer / job_id), the side panel and the status line say it too.
 *
 * Everything comes from this service with the caller's key (kept in sessionStorage); no tiles, no CDN: the SD
 * roads are the base map. The page's state is window.priordriveViewer (read by tests and handy in a console).
 */
"use strict";

(function () {
  const KEY_STORE = "priordrive.key";
  const PAGE_LIMIT = 10000; // features per GET /v1/elements page (the API's maximum)
  const MAX_PER_LAYER = 100000; // stop paging a layer past this many features (the page stays responsive)
  const EARTH_R = 6378137.0; // WGS84 semi-major axis, metres: only for drawing the window outline on the map
  const LAYER_ORDER = ["sd", "hd", "local", "crowd"]; // base first; unknown layers after these

  const state = {
    layers: [], // from GET /v1/capabilities
    limits: null,
    style: null,
    counts: {}, // layer -> features received for loadedBbox
    drawn: {}, // layer -> features drawn on the map
    truncated: {}, // layer -> stopped at MAX_PER_LAYER
    localMaps: { raw: 0, optimized: 0 }, // local features drawn from raw uploads / from optimized maps
    loading: false,
    loadedBbox: null, // [minlon, minlat, maxlon, maxlat] of the last finished load
    selected: null, // properties (+ id) of the clicked element
    pose: null, // {lat, lon, yaw} of the last pose query
    priorsQuery: null, // the query string sent to GET /v1/priors
    priors: null, // its parsed response, as returned
    egoDrawn: 0, // elements drawn in the ego window
    errors: [],
  };
  window.priordriveViewer = state;

  const $ = (id) => document.getElementById(id);
  const statusEl = $("status");
  function setStatus(text, isError) {
    statusEl.textContent = text;
    statusEl.className = isError ? "error" : "";
    if (isError) state.errors.push(text);
  }

  const keyInput = $("key");
  keyInput.value = sessionStorage.getItem(KEY_STORE) || "";
  function key() {
    return sessionStorage.getItem(KEY_STORE) || "";
  }

  async function api(path, auth) {
    const headers = { Accept: "application/json" };
    if (auth) headers.Authorization = "Bearer " + key();
    const resp = await fetch(path, { headers });
    const body = await resp.json().catch(() => null);
    if (!resp.ok) {
      const detail = body && body.detail ? body.detail : resp.statusText;
      throw new Error(`${path.split("?")[0]}: ${resp.status} ${detail}`);
    }
    return body;
  }

  // --- map -------------------------------------------------------------------------------------------------
  const renderer = L.canvas({ tolerance: 6 });
  const map = L.map("map", { preferCanvas: true, renderer, zoomSnap: 0.25 }).setView([0, 0], 2);
  window.priordriveMap = map;
  map.attributionControl.addAttribution("map data: the sources in each element's properties");
  const groups = {}; // layer -> L.GeoJSON
  let layerControl = null;
  const poseGroup = L.layerGroup().addTo(map);

  function classColour(layer, cls) {
    const s = state.style;
    return (s.classes && s.classes[cls]) || (s.layers && s.layers[layer]) || "#607d8b";
  }

  function lineStyle(layer) {
    return (feature) => {
      const cls = feature.properties["class"];
      const local = layer !== "sd" && layer !== "hd";
      return {
        color: classColour(layer, cls),
        weight: layer === "sd" ? 3 : 2,
        opacity: layer === "sd" ? 0.9 : 0.95,
        dashArray: local ? "5 4" : null,
        fill: feature.geometry.type === "Polygon",
        fillOpacity: 0.15,
      };
    };
  }

  function orderedLayers(names) {
    return names.slice().sort((a, b) => {
      const ia = LAYER_ORDER.indexOf(a), ib = LAYER_ORDER.indexOf(b);
      return (ia < 0 ? 99 : ia) - (ib < 0 ? 99 : ib);
    });
  }

  function buildLayers() {
    const overlays = {};
    for (const name of orderedLayers(state.layers)) {
      const g = L.geoJSON(null, {
        style: lineStyle(name),
        onEachFeature: (feature, lyr) => lyr.on("click", (ev) => select(feature, ev.latlng)),
      });
      g.addTo(map);
      groups[name] = g;
      overlays[name] = g;
    }
    layerControl = L.control.layers(null, overlays, { collapsed: false }).addTo(map);
    const legend = L.control({ position: "bottomleft" });
    legend.onAdd = () => {
      const div = L.DomUtil.create("div", "legend");
      div.innerHTML = Object.entries(state.style.classes)
        .map(([c, col]) => `<div><i style="background:${col}"></i>${c}</div>`)
        .join("") + "<div>local: dashed, each upload's newest map</div>" +
        "<div>(optimized where a job made one, else raw)</div>";
      return div;
    };
    legend.addTo(map);
  }

  // --- element properties ------------------------------------------------------------------------------------
  function age(seconds) {
    if (seconds === undefined || seconds === null) return "";
    const s = Math.max(0, seconds);
    if (s < 120) return `${s.toFixed(0)} s`;
    if (s < 7200) return `${(s / 60).toFixed(0)} min`;
    if (s < 172800) return `${(s / 3600).toFixed(1)} h`;
    return `${(s / 86400).toFixed(1)} d`;
  }

  // Which map of its upload a local feature comes from (GET /v1/elements properties version, producer, job_id).
  function whichMap(p) {
    if (!p.upload_id) return "";
    return p.version ? `optimized v${p.version} by ${p.producer}, job ${p.job_id}` : `raw, as uploaded (${p.producer})`;
  }

  function select(feature, latlng) {
    const p = feature.properties;
    state.selected = Object.assign({ id: feature.id }, p);
    const rows = [
      ["id", feature.id], ["layer", p.layer], ["class", p["class"]], ["source", p.source],
      ["version", p.upload_id ? undefined : p.version], ["map", whichMap(p)], ["upload", p.upload_id], ["index", p.index], ["vehicle", p.vehicle_id], ["trip", p.trip_id],
      ["score", p.score], ["timestamp", p.timestamp], ["age", age(p.age_s)],
    ];
    if (p.attributes) rows.push(["attributes", JSON.stringify(p.attributes)]);
    const table = $("props");
    table.replaceChildren();
    for (const [k, v] of rows) {
      if (v === undefined || v === null || v === "") continue;
      const tr = table.insertRow();
      tr.insertCell().textContent = k;
      tr.insertCell().textContent = String(v);
    }
    $("props-hint").textContent = "";
    const what = p.upload_id ? `${p.upload_id} #${p.index}<br>${whichMap(p)}` : `${p.source}@${p.version}`;
    L.popup().setLatLng(latlng).setContent(`${p.layer} ${p["class"]}<br>${what}`).openOn(map);
  }

  // --- loading a bbox ----------------------------------------------------------------------------------------
  let generation = 0;

  function parseBbox(text) {
    const v = text.split(",").map(Number);
    if (v.length !== 4 || v.some((x) => !Number.isFinite(x)) || v[0] > v[2] || v[1] > v[3]) return null;
    return v;
  }

  async function loadBbox(bbox) {
    if (!key()) {
      setStatus("enter a researcher or ops key first", true);
      return;
    }
    const cap = state.limits.elements_max_bbox_deg2;
    const area = (bbox[2] - bbox[0]) * (bbox[3] - bbox[1]);
    if (area > cap) {
      setStatus(`bbox covers ${area.toFixed(3)} square degrees, over the cap of ${cap}: zoom in`, true);
      return;
    }
    const gen = ++generation;
    state.loading = true;
    $("bbox").value = bbox.map((x) => x.toFixed(6)).join(",");
    const counts = {}, truncated = {}, localMaps = { raw: 0, optimized: 0 };
    try {
      for (const name of orderedLayers(state.layers)) {
        groups[name].clearLayers();
        counts[name] = 0;
        truncated[name] = false;
        let cursor = null;
        do {
          setStatus(`loading ${name}: ${counts[name]} ...`);
          // map=newest: the local layer as GET /v1/priors serves it (imported layers list alike in every mode)
          let url = `/v1/elements?layer=${name}&map=newest&limit=${PAGE_LIMIT}&bbox=${bbox.join(",")}`;
          if (cursor) url += `&cursor=${cursor}`;
          const page = await api(url, true);
          if (gen !== generation) return; // a newer load started
          groups[name].addData(page);
          counts[name] += page.features.length;
          for (const f of page.features) {
            if (f.properties.upload_id) localMaps[f.properties.version ? "optimized" : "raw"] += 1;
          }
          cursor = page.next || null;
          if (cursor && counts[name] >= MAX_PER_LAYER) {
            truncated[name] = true;
            cursor = null;
          }
        } while (cursor);
      }
      state.counts = counts;
      state.truncated = truncated;
      state.localMaps = localMaps;
      state.drawn = Object.fromEntries(Object.entries(groups).map(([n, g]) => [n, g.getLayers().length]));
      state.loadedBbox = bbox;
      const summary = Object.entries(counts)
        .map(([n, c]) => `${n} ${c}${truncated[n] ? "+ (truncated)" : ""}`)
        .join(", ") + ` (local: ${localMaps.optimized} from optimized maps, ${localMaps.raw} raw)`;
      setStatus(summary);
    } catch (err) {
      setStatus(String(err.message || err), true);
    } finally {
      if (gen === generation) state.loading = false;
    }
  }

  function showBbox(bbox) {
    map.fitBounds([[bbox[1], bbox[0]], [bbox[3], bbox[2]]]);
    return loadBbox(bbox);
  }

  // --- the pose tool ---------------------------------------------------------------------------------------------
  let poseMode = false, poseStart = null, poseLine = null;

  function setPoseMode(on) {
    poseMode = on;
    $("pose-tool").setAttribute("aria-pressed", String(on));
    $("map").classList.toggle("pose-mode", on);
    if (on) map.dragging.disable();
    else map.dragging.enable();
  }

  function enuOffset(origin, latlng) {
    const rad = Math.PI / 180;
    const e = (latlng.lng - origin.lng) * rad * EARTH_R * Math.cos(origin.lat * rad);
    const n = (latlng.lat - origin.lat) * rad * EARTH_R;
    return [e, n];
  }

  function egoToLatLng(origin, yaw, x, y) {
    // ego (x forward, y left) -> ENU by the yaw, then a local tangent plane: for the outline drawing only.
    const e = x * Math.cos(yaw) - y * Math.sin(yaw);
    const n = x * Math.sin(yaw) + y * Math.cos(yaw);
    const rad = Math.PI / 180;
    return [origin.lat + n / EARTH_R / rad, origin.lng + e / (EARTH_R * Math.cos(origin.lat * rad)) / rad];
  }

  map.on("mousedown", (ev) => {
    if (!poseMode) return;
    poseStart = ev.latlng;
    poseGroup.clearLayers();
    poseLine = L.polyline([poseStart, poseStart], { color: "#000", weight: 2 }).addTo(poseGroup);
  });
  map.on("mousemove", (ev) => {
    if (poseMode && poseStart && poseLine) poseLine.setLatLngs([poseStart, ev.latlng]);
  });
  map.on("mouseup", (ev) => {
    if (!poseMode || !poseStart) return;
    const [e, n] = enuOffset(poseStart, ev.latlng);
    // yaw: radians ENU, 0 = east, counter-clockwise (GET /v1/capabilities "frame"); a click without a drag faces east.
    const yaw = Math.hypot(e, n) > 0.5 ? Math.atan2(n, e) : 0;
    const origin = poseStart;
    poseStart = null;
    queryPriors(origin.lat, origin.lng, yaw);
  });

  async function queryPriors(lat, lon, yaw) {
    const q = `lat=${lat.toFixed(7)}&lon=${lon.toFixed(7)}&yaw=${yaw.toFixed(6)}`;
    state.pose = { lat: Number(lat.toFixed(7)), lon: Number(lon.toFixed(7)), yaw: Number(yaw.toFixed(6)) };
    state.priorsQuery = q;
    state.priors = null;
    $("pose-summary").textContent = "asking GET /v1/priors ...";
    try {
      const body = await api(`/v1/priors?${q}`, true);
      if (state.priorsQuery !== q) return;
      state.priors = body;
      $("priors-json").textContent = JSON.stringify(body, null, 1);
      drawPoseOnMap(body);
      drawEgo(body);
    } catch (err) {
      $("pose-summary").textContent = String(err.message || err);
      state.errors.push(String(err.message || err));
    }
  }

  function drawPoseOnMap(body) {
    const origin = L.latLng(body.pose.lat, body.pose.lon);
    const rx = body.frame.range_x, ry = body.frame.range_y, yaw = body.pose.yaw;
    poseGroup.clearLayers();
    const corners = [[rx, ry], [rx, -ry], [-rx, -ry], [-rx, ry]].map(([x, y]) => egoToLatLng(origin, yaw, x, y));
    L.polygon(corners, { color: "#000", weight: 1, fill: false, dashArray: "3 3", interactive: false }).addTo(poseGroup);
    L.polyline([origin, egoToLatLng(origin, yaw, rx * 0.5, 0)], { color: "#000", weight: 3, interactive: false })
      .addTo(poseGroup);
    L.circleMarker(origin, { radius: 4, color: "#000", fill: true, fillOpacity: 1, interactive: false })
      .addTo(poseGroup);
  }

  // Ego window as the BEV plots draw it: x (forward) up, y (left) to the left; SVG units are metres.
  function drawEgo(body) {
    const svg = $("ego");
    const rx = body.frame.range_x, ry = body.frame.range_y, m = 1.0;
    svg.setAttribute("viewBox", `${-ry - m} ${-rx - m} ${2 * (ry + m)} ${2 * (rx + m)}`);
    const ns = "http://www.w3.org/2000/svg";
    svg.replaceChildren();
    const add = (tag, attrs) => {
      const el = document.createElementNS(ns, tag);
      for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
      svg.appendChild(el);
      return el;
    };
    add("rect", { x: -ry, y: -rx, width: 2 * ry, height: 2 * rx, fill: "none", stroke: "#999",
      "stroke-width": 1, "vector-effect": "non-scaling-stroke" });
    let drawn = 0;
    const polyline = (layer, el) => {
      const pts = el.points.map(([x, y]) => `${-y},${-x}`).join(" ");
      const ring = el["class"] === "ped_crossing";
      add(ring ? "polygon" : "polyline", {
        points: pts, fill: "none", stroke: layer === "sd" ? state.style.layers.sd : classColour(layer, el["class"]),
        "stroke-width": layer === "sd" ? 3 : 2, "stroke-dasharray": layer === "local" ? "4 3" : "none",
        "vector-effect": "non-scaling-stroke", "data-layer": layer,
      });
      drawn += 1;
    };
    const layers = body.layers || {};
    const counts = {};
    for (const [layer, items] of Object.entries(layers)) {
      counts[layer] = 0;
      for (const item of items) {
        const els = item.elements ? item.elements : [item]; // a local item is one uploaded map
        for (const el of els) {
          polyline(layer, el);
          counts[layer] += 1;
        }
      }
    }
    // the ego vehicle: an arrow along +x
    add("polygon", { points: "-1,2 1,2 0,-2.5", fill: "#000" });
    state.egoDrawn = drawn;
    $("pose-hint").textContent = "";
    $("pose-summary").textContent =
      `lat ${body.pose.lat}, lon ${body.pose.lon}, yaw ${body.pose.yaw} rad: ` +
      Object.entries(counts).map(([l, c]) => `${l} ${c}`).join(", ") +
      (layers.local ? ` (${layers.local.length} local maps, ${layers.local.filter((m) => m.version).length} optimized)` : "");
  }

  // --- controls ------------------------------------------------------------------------------------------------
  $("save-key").addEventListener("click", () => {
    sessionStorage.setItem(KEY_STORE, keyInput.value.trim());
    if (state.loadedBbox) loadBbox(state.loadedBbox);
    else setStatus("key saved for this tab");
  });
  $("go").addEventListener("click", () => {
    const b = parseBbox($("bbox").value);
    if (!b) setStatus("bbox must be minlon,minlat,maxlon,maxlat", true);
    else showBbox(b);
  });
  $("load-view").addEventListener("click", () => {
    const b = map.getBounds();
    loadBbox([b.getWest(), b.getSouth(), b.getEast(), b.getNorth()]);
  });
  $("pose-tool").addEventListener("click", () => setPoseMode(!poseMode));

  async function start() {
    try {
      const [caps, style] = await Promise.all([api("/v1/capabilities", false), api("/viewer/style.json", false)]);
      state.layers = caps.layers;
      state.limits = caps.limits;
      state.style = style;
      buildLayers();
    } catch (err) {
      setStatus(String(err.message || err), true);
      return;
    }
    const b = parseBbox(new URLSearchParams(location.search).get("bbox") || "");
    if (b) await showBbox(b);
    else setStatus(key() ? "enter a bbox" : "enter a researcher or ops key and a bbox");
    state.ready = true;
  }
  start();
})();
