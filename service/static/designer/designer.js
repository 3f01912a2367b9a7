// The noise designer: controls from the service's schema, live texture, spectrum and
// render views, exports and a state-restoring link. Plain ES modules, no build step.

import { ProblemError, apiKey, call, getJSON, setApiKey } from "./api.js";
import { buildControls, showFieldErrors } from "./controls.js";
import { textureExports } from "./export.js";
import { planeOBJ, sphereOBJ, stlBounds, textBounds } from "./meshes.js";

const $ = (id) => document.getElementById(id);
const DEBOUNCE_MS = 180;
const RENDER_SIZE = [320, 240];
const SPECTRUM_DECADES = 6;
const BUILTIN = {
  sphere: { text: sphereOBJ(), name: "sphere.obj", target: [0, 0, 0], dist: 3.2, az: 35, el: 25, fov: 40, minEl: -85 },
  plane: { text: planeOBJ(), name: "plane.obj", target: [0, 0, 0], dist: 4, az: 20, el: 12, fov: 50, minEl: 2 },
};

const app = {
  info: null,
  schemas: null,
  controls: [],
  noiseDefaults: {},
  textureDefaults: {},
  state: null, // {noise, texture, view}
  meshFile: null, // {blob, name, target, dist, minEl, store}
  errors: { texture: [], spectrum: [], render: [] },
  aborts: {},
  aborted: {}, // requests aborted, per view
  timers: {},
  serial: { texture: 0, spectrum: 0, render: 0 },
  lastTexture: null,
  lastDownload: null,
  exportTab: "curl",
};
window.designer = app; // for the browser tests and the curious

// -- state -------------------------------------------------------------------------------

const same = (a, b) => JSON.stringify(a) === JSON.stringify(b);

function defaultView() {
  const b = BUILTIN.sphere;
  const mode = app.schemas.RenderParams.properties.mode.default;
  return { mesh: "sphere", mode, az: b.az, el: b.el, dist: b.dist };
}

function readControls() {
  const noise = {};
  const texture = {};
  for (const c of app.controls) {
    const v = c.get();
    const [head, name] = c.path.split(".");
    if (head === "noise") {
      if (name === "transform") noise.transform = v === null ? null : { scale: v };
      else noise[name] = v;
    } else {
      texture[head] = v;
    }
  }
  app.state.noise = noise;
  app.state.texture = texture;
}

function writeControls() {
  for (const c of app.controls) {
    const [head, name] = c.path.split(".");
    if (head === "noise") {
      const v = app.state.noise[name];
      c.set(name === "transform" ? (v?.scale ?? null) : v);
    } else {
      c.set(app.state.texture[head]);
    }
  }
  $("render-mesh").value = app.state.view.mesh === "file" && !app.meshFile ? "sphere" : app.state.view.mesh;
  $("render-mode").value = app.state.view.mode;
}

// the fields that differ from the service's defaults (empty inputs keep the default)
function changed(values, defaults) {
  const out = {};
  for (const [k, v] of Object.entries(values)) {
    if (v === undefined || v === null || v === "" || same(v, defaults[k])) continue;
    out[k] = v;
  }
  return out;
}

const noiseBody = () => changed(app.state.noise, app.noiseDefaults);

// the /v1/texture request of the page's state. frames > 1 animate: the view plays the
// loop as an animated WebP, downloads take the flipbook atlas (PNG, EXR) or the WebP;
// `level0` leaves mipmaps out (the views show level 0, and the MIP view asks for each
// level as the plain texture of its size)
function textureBody(format = "png", animation = "webp", level0 = false) {
  const t = app.state.texture;
  const body = { noise: noiseBody(), ...changed(t, app.textureDefaults) };
  body.width = t.width ?? app.textureDefaults.width;
  body.height = t.height ?? app.textureDefaults.height;
  if (format !== "png") body.format = format;
  if ((body.frames ?? 1) > 1) body.animation = animation;
  if (level0 || body.animation) delete body.mipmaps; // an animation holds level 0 frames
  return body;
}

function stateForURL() {
  return {
    noise: noiseBody(),
    texture: changed(app.state.texture, app.textureDefaults),
    view: app.state.view,
  };
}

function stateFromURL() {
  const hash = new URLSearchParams(location.hash.slice(1));
  const text = hash.get("state");
  const state = {
    noise: { ...app.noiseDefaults },
    texture: { ...app.textureDefaults },
    view: defaultView(),
  };
  if (!text) return state;
  try {
    const saved = JSON.parse(text);
    Object.assign(state.noise, saved.noise || {});
    Object.assign(state.texture, saved.texture || {});
    Object.assign(state.view, saved.view || {});
  } catch {
    // an unreadable link opens the defaults
  }
  return state;
}

function stateLink() {
  const hash = new URLSearchParams({ state: JSON.stringify(stateForURL()) });
  return `${location.origin}${location.pathname}#${hash}`;
}

// -- views -------------------------------------------------------------------------------

// A control moved: the view's answer in flight is stale, so it is aborted now, and the
// next request waits for the control to rest for `delay` ms.
function schedule(view, fn, delay = DEBOUNCE_MS) {
  cancel(view);
  clearTimeout(app.timers[view]);
  app.timers[view] = setTimeout(() => {
    delete app.timers[view];
    fn();
  }, delay);
}

function cancel(view) {
  const ctl = app.aborts[view];
  if (!ctl) return;
  ctl.abort();
  app.aborts[view] = null;
  app.aborted[view] = (app.aborted[view] || 0) + 1;
}

// no request of `view` waiting for its debounce or in flight
app.idle = (view) => !app.timers[view] && !app.aborts[view];

function showTimings(view, t) {
  const parts = [`${t.round_trip_ms} ms`];
  if (t.server_ms !== undefined) parts.push(`server ${t.server_ms.toFixed(0)} ms`);
  if (t.stages) {
    const s = Object.entries(t.stages)
      .filter(([k]) => k !== "request")
      .map(([k, v]) => `${k} ${(1000 * v).toFixed(0)}`)
      .join(" · ");
    if (s) parts.push(s);
  }
  $(`${view}-timings`).textContent = parts.join(" | ");
}

function setStatus(view, text, busy = false) {
  const o = $(`${view}-status`);
  o.textContent = text;
  o.classList.toggle("busy", busy);
  document.getElementById(`${view}-view`).dataset.state = busy ? "busy" : text ? "error" : "ok";
}

// One view's request, `send(signal)` (resolving to `call`'s answer): the previous one
// aborted, errors placed beside their controls.
async function request(view, send, onDone, onFail) {
  cancel(view);
  const ctl = new AbortController();
  app.aborts[view] = ctl;
  setStatus(view, "updating…", true);
  try {
    const answer = await send(ctl.signal);
    const { response, timings } = answer;
    const result = await onDone(response, answer);
    if (ctl.signal.aborted) return;
    app.errors[view] = [];
    showTimings(view, timings);
    setStatus(view, "");
    return result;
  } catch (err) {
    if (err.name === "AbortError" || ctl.signal.aborted) return;
    onFail?.();
    if (err instanceof ProblemError) {
      if (err.status === 401) askForKey(err.message);
      app.errors[view] = err.fieldErrors;
      if (err.timings) showTimings(view, err.timings);
      const lines = err.fieldErrors.map((e) => (e.field ? `${e.field}: ${e.message}` : e.message));
      setStatus(view, `${err.status} ${err.problem.title || ""}: ${lines.join("; ")}`);
    } else {
      app.errors[view] = [];
      setStatus(view, `request failed: ${err.message}`);
    }
  } finally {
    if (app.aborts[view] === ctl) {
      app.aborts[view] = null;
      app.serial[view] += 1;
      document.body.dataset[`${view}Serial`] = app.serial[view];
    }
    placeErrors();
  }
}

// Field errors beside their controls. A spectrum refused for the noise type (no analytic
// spectrum for Perlin or wavelet noise) is the view's limit, not the control's error.
function placeErrors() {
  const spectrum = app.errors.spectrum.filter((e) => e.field !== "noise.type");
  showFieldErrors(app.controls, { ...app.errors, spectrum });
}

// Shows `blob` in `img` once it has loaded, then frees the object URL it replaces
// (kept in app[urlKey]), so that a stream of updates holds one image per view.
async function showImage(img, blob, urlKey) {
  const url = URL.createObjectURL(blob);
  await new Promise((resolve, reject) => {
    img.onload = resolve;
    img.onerror = reject;
    img.src = url;
  });
  if (app[urlKey]) URL.revokeObjectURL(app[urlKey]);
  app[urlKey] = url;
}

function updateTexture() {
  const body = textureBody("png", "webp", true);
  request("texture", (signal) => call("/v1/texture", { body, signal }), async (response) => {
    const bytes = new Uint8Array(await response.arrayBuffer());
    const img = $("texture-img");
    const type = response.headers.get("content-type") || "image/png";
    await showImage(img, new Blob([bytes], { type }), "lastTextureURL");
    app.lastTexture = { bytes, body };
    drawTiled(img, body.tileable && !body.animation);
    await drawMips(img, body, Boolean(app.state.texture.mipmaps) && !body.animation);
  });
}

// The MIP chain below level 0, each level the service's plain texture of its size (the
// same bytes as that level of a `mipmaps` answer), side by side at their own sizes and
// magnified to level 0's height beneath, nearest texel, so that coarse levels show
// their texels. A newer texture aborts the levels still loading.
async function drawMips(img, body, show) {
  app.mipAbort?.abort();
  $("mips-box").hidden = !show;
  if (!show) return;
  const ctl = new AbortController();
  app.mipAbort = ctl;
  const levels = [img];
  let [w, h] = [body.width, body.height];
  while (w > 1 || h > 1) {
    [w, h] = [Math.max(1, w >> 1), Math.max(1, h >> 1)];
    const { response } = await call("/v1/texture", { body: { ...body, width: w, height: h }, signal: ctl.signal });
    const level = new Image();
    await showImage(level, await response.blob(), `lastMipURL${levels.length}`);
    if (ctl.signal.aborted) return;
    levels.push(level);
  }
  const c = $("mips");
  const H = img.naturalHeight;
  c.width = levels.reduce((x, l) => x + l.naturalWidth + 4, 0);
  c.height = 2 * H + 4;
  const g = c.getContext("2d");
  g.imageSmoothingEnabled = false;
  let x = 0;
  for (const l of levels) {
    g.drawImage(l, x, H - l.naturalHeight);
    const scale = H / l.naturalHeight;
    g.drawImage(l, x, H + 4, Math.min(l.naturalWidth * scale, c.width - x), H);
    x += l.naturalWidth + 4;
  }
  $("mips").dataset.levels = String(levels.length);
}

function drawTiled(img, tileable) {
  $("tiled-box").hidden = !tileable;
  if (!tileable) return;
  const c = $("tiled");
  c.width = 2 * img.naturalWidth;
  c.height = 2 * img.naturalHeight;
  const g = c.getContext("2d");
  for (const [x, y] of [[0, 0], [1, 0], [0, 1], [1, 1]]) {
    g.drawImage(img, x * img.naturalWidth, y * img.naturalHeight);
  }
}

// log10(S / max S) over SPECTRUM_DECADES decades, dark to light
const RAMP = [[0, [8, 9, 20]], [0.35, [84, 32, 120]], [0.65, [212, 72, 66]], [0.85, [250, 160, 60]], [1, [252, 250, 200]]];
function ramp(t) {
  for (let k = 1; k < RAMP.length; k++) {
    const [t1, c1] = RAMP[k];
    const [t0, c0] = RAMP[k - 1];
    if (t <= t1) return c0.map((c, i) => c + ((c1[i] - c) * (t - t0)) / (t1 - t0));
  }
  return RAMP[RAMP.length - 1][1];
}

function updateSpectrum() {
  // the schema's default grid, within the server's limit
  const deflt = app.schemas.SpectrumRequest.properties.size.default;
  const size = Math.min(deflt, app.info.limits.max_spectrum_size ?? deflt);
  const body = { noise: noiseBody(), mode: "planar", size };
  request("spectrum", (signal) => call("/v1/spectrum", { body, signal }), async (response) => {
    const s = await response.json();
    const n = s.power.length;
    const c = $("spectrum");
    c.width = c.height = n;
    const g = c.getContext("2d");
    const img = g.createImageData(n, n);
    const peak = Math.max(...s.power.flat()) || 1;
    for (let row = 0; row < n; row++) {
      for (let col = 0; col < n; col++) {
        const v = s.power[row][col] / peak;
        const t = v > 0 ? Math.max(0, 1 + Math.log10(v) / SPECTRUM_DECADES) : 0;
        const [r, gg, b] = ramp(t);
        const k = 4 * ((n - 1 - row) * n + col); // +xi_y up
        img.data.set([r, gg, b, 255], k);
      }
    }
    g.putImageData(img, 0, 0);
    app.lastSpectrum = { body, variance: s.variance };
    $("variance").textContent = s.variance.toPrecision(5);
    $("variance-truncated").textContent = s.variance_truncated.toPrecision(5);
    const f = s.frequencies;
    $("spectrum-range").textContent = `${f[0].toPrecision(3)} … ${f[f.length - 1].toPrecision(3)} cycles/unit, ${SPECTRUM_DECADES} decades`;
  }, () => {
    for (const id of ["variance", "variance-truncated", "spectrum-range"]) $(id).textContent = "–";
  });
}

// the mesh the render shows: the chosen file or a built-in, one object for as long as it
// is chosen (it holds its stored copy)
function currentMesh() {
  const v = app.state.view;
  if (v.mesh === "file" && app.meshFile) return app.meshFile;
  const b = BUILTIN[v.mesh] || BUILTIN.sphere;
  b.blob ??= new Blob([b.text], { type: "text/plain" });
  return b;
}

// The orbit camera around the mesh's centre; a mesh whose bounds the page cannot read
// is framed by the service (three-quarter view) and does not orbit.
function camera(mesh) {
  if (mesh.autoFrame) return { fov_deg: mesh.fov, width: RENDER_SIZE[0], height: RENDER_SIZE[1] };
  const v = app.state.view;
  const az = (v.az * Math.PI) / 180;
  const el = (v.el * Math.PI) / 180;
  const t = mesh.target;
  const d = v.dist;
  const position = [
    t[0] + d * Math.cos(el) * Math.sin(az),
    t[1] + d * Math.sin(el),
    t[2] + d * Math.cos(el) * Math.cos(az),
  ];
  return { position, look_at: t, fov_deg: mesh.fov, width: RENDER_SIZE[0], height: RENDER_SIZE[1] };
}

// -- stored meshes -------------------------------------------------------------------------

// The render's mesh is stored once (POST /v1/meshes) and named by its id, so that an orbit
// sends a few hundred bytes of JSON instead of the file again. A mesh the service does not
// keep (its share full, 429; a service without stored meshes) goes with each request as a
// multipart upload, as it did before. `mesh.store` is {id, ready} from the first request
// until another mesh is chosen; `mesh.refused` marks a mesh the service would not keep.

// deletes of meshes no longer shown, in flight: a new mesh is stored after them, so that
// a key's share holds the page's one mesh and is not found full by its own leftovers
let dropping = Promise.resolve();

function abortError() {
  return new DOMException("the request was aborted", "AbortError");
}

// `promise`, or an AbortError as soon as `signal` aborts (the promise goes on)
function untilAborted(promise, signal) {
  if (!signal) return promise;
  return new Promise((resolve, reject) => {
    const stop = () => reject(abortError());
    signal.addEventListener("abort", stop, { once: true });
    promise.then(resolve, reject).finally(() => signal.removeEventListener("abort", stop));
  });
}

// The id of `mesh`'s stored copy, storing it first (null: upload it with the request). An
// aborted render does not abort the store: the next render of the mesh uses it.
function stored(mesh, signal) {
  if (signal?.aborted) return Promise.reject(abortError());
  if (mesh.refused) return Promise.resolve(null);
  if (!mesh.store) {
    const store = { id: null };
    store.ready = dropping
      .then(() => storeMesh(mesh))
      .then((id) => {
        store.id = id;
        if (!id && mesh.store === store) mesh.store = null; // tried again next time
        return id;
      });
    mesh.store = store;
  }
  return untilAborted(mesh.store.ready, signal);
}

async function storeMesh(mesh) {
  const form = new FormData();
  form.append("mesh", mesh.blob, mesh.name);
  try {
    const { response } = await call("/v1/meshes", { body: form });
    return (await response.json()).id;
  } catch (err) {
    // a full share, a file the service refuses (the upload's render then says why) or no
    // such route: uploads from now on. A missing key or a lost connection: the render's
    // own upload reports it, and the next render tries to store again.
    if (err instanceof ProblemError && err.status !== 401) mesh.refused = true;
    return null;
  }
}

// the service no longer has the copy `id` (expired, deleted, or the service restarted)
function forget(mesh, id) {
  if (mesh.store?.id === id) mesh.store = null;
}

// `mesh` is no longer shown: its stored copy is deleted (best effort, errors ignored)
function release(mesh) {
  if (!mesh) return;
  const store = mesh.store;
  mesh.store = null;
  mesh.refused = false; // chosen again, it is offered to the service again
  if (store) dropping = Promise.all([dropping, store.ready.then((id) => id && drop(id))]);
}

function drop(id, keepalive = false) {
  return call(`/v1/meshes/${encodeURIComponent(id)}`, { method: "DELETE", keepalive }).catch(() => {});
}

const namesMeshId = (err) =>
  err instanceof ProblemError && err.status === 422 && err.fieldErrors.some((e) => e.field === "mesh_id");

// A mesh route's request for `mesh`: JSON naming its stored copy (stored again, once, when
// the service no longer has it), else the file and `params` as multipart. Resolves to
// `call`'s answer and `meshId`, the stored copy it named (null: uploaded).
async function callMesh(mesh, path, params, { signal, accept } = {}) {
  for (let tries = 0; tries < 2; tries++) {
    const id = await stored(mesh, signal);
    if (!id) break;
    try {
      const answer = await call(path, { body: { ...params, mesh_id: id }, signal, accept });
      return { ...answer, meshId: id };
    } catch (err) {
      if (!namesMeshId(err)) throw err;
      forget(mesh, id);
    }
  }
  const form = new FormData();
  form.append("mesh", mesh.blob, mesh.name);
  form.append("params", JSON.stringify(params));
  return { ...(await call(path, { body: form, signal, accept })), meshId: null };
}

// a closing page frees its stored meshes at once rather than at their expiry
window.addEventListener("pagehide", () => {
  for (const mesh of [...Object.values(BUILTIN), app.meshFile]) {
    if (mesh?.store?.id) drop(mesh.store.id, true);
  }
});

function updateRender() {
  const mesh = currentMesh();
  const params = { noise: noiseBody(), mode: app.state.view.mode, camera: camera(mesh) };
  const send = (signal) => callMesh(mesh, "/v1/render", params, { signal });
  request("render", send, async (response, answer) => {
    const blob = await response.blob();
    const bytes = new Uint8Array(await blob.arrayBuffer());
    await showImage($("render-img"), blob, "lastRenderURL");
    app.lastRender = { bytes, params, mesh: mesh.name, mesh_id: answer.meshId };
  });
}

function updateExports() {
  const keyed = app.info?.auth === "keys";
  const out = textureExports(textureBody(), location.origin, { keyed });
  out.link = stateLink();
  app.exports = out;
  $("export-text").value = out[app.exportTab];
  $("state-link").href = out.link;
  history.replaceState(null, "", out.link);
}

function changedAll({ render = true } = {}) {
  readControls();
  updateExports();
  schedule("texture", updateTexture);
  schedule("spectrum", updateSpectrum);
  if (render) schedule("render", updateRender, DEBOUNCE_MS + 60);
}

// -- the render's camera and meshes --------------------------------------------------------

function setupOrbit() {
  const frame = $("render-frame");
  let drag = null;
  frame.addEventListener("pointerdown", (e) => {
    if (currentMesh().autoFrame) return;
    drag = { x: e.clientX, y: e.clientY, az: app.state.view.az, el: app.state.view.el };
    frame.setPointerCapture(e.pointerId);
  });
  frame.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const minEl = currentMesh().minEl ?? -85;
    app.state.view.az = drag.az - 0.5 * (e.clientX - drag.x);
    app.state.view.el = Math.max(minEl, Math.min(85, drag.el + 0.5 * (e.clientY - drag.y)));
    updateExports();
    schedule("render", updateRender, 60);
  });
  frame.addEventListener("pointerup", () => (drag = null));
  frame.addEventListener(
    "wheel",
    (e) => {
      e.preventDefault();
      if (currentMesh().autoFrame) return;
      app.state.view.dist *= e.deltaY > 0 ? 1.1 : 1 / 1.1;
      updateExports();
      schedule("render", updateRender, 80);
    },
    { passive: false },
  );
  frame.addEventListener("dragover", (e) => {
    e.preventDefault();
    frame.classList.add("drop");
  });
  frame.addEventListener("dragleave", () => frame.classList.remove("drop"));
  frame.addEventListener("drop", (e) => {
    e.preventDefault();
    frame.classList.remove("drop");
    const file = e.dataTransfer?.files?.[0];
    if (file) useFile(file);
  });
  $("mesh-file").addEventListener("change", (e) => e.target.files[0] && useFile(e.target.files[0]));
  $("render-mesh").addEventListener("change", (e) => {
    const b = BUILTIN[e.target.value];
    const before = currentMesh();
    app.state.view.mesh = e.target.value;
    if (currentMesh() !== before) release(before);
    if (b) Object.assign(app.state.view, { az: b.az, el: b.el, dist: b.dist });
    $("orbit-note").textContent = currentMesh().autoFrame ? "(framed by the service: no orbit)" : "";
    updateExports();
    schedule("render", updateRender, 0);
  });
  $("render-mode").addEventListener("change", (e) => {
    app.state.view.mode = e.target.value;
    updateExports();
    schedule("render", updateRender, 0);
  });
}

// A dropped or chosen mesh file: its format from the extension (the service checks it),
// its bounds read here for OBJ and OFF so that the camera can circle it.
async function useFile(file) {
  const ext = file.name.split(".").pop().toLowerCase();
  const formats = app.info.mesh_formats || [];
  if (!formats.includes(ext)) {
    setStatus("render", `mesh: .${ext} is not one of ${formats.join(", ")}`);
    return;
  }
  let box = null;
  if (ext === "obj" || ext === "off") box = textBounds(await file.text(), ext);
  if (ext === "stl") box = stlBounds(await file.arrayBuffer());
  const fov = 40;
  let target = [0, 0, 0];
  let dist = 3;
  if (box) {
    target = box.min.map((m, k) => (m + box.max[k]) / 2);
    const radius = Math.hypot(...box.max.map((m, k) => m - box.min[k])) / 2 || 1;
    dist = (1.15 * radius) / Math.sin((fov * Math.PI) / 360);
  }
  release(currentMesh());
  release(app.meshFile);
  app.meshFile = { blob: file, name: `mesh.${ext}`, target, dist, fov, minEl: -85, autoFrame: !box };
  $("orbit-note").textContent = box ? "" : `(the service frames .${ext} files: no orbit)`;
  const opt = $("render-mesh").querySelector("option[value=file]");
  opt.disabled = false;
  opt.textContent = `dropped: ${file.name}`;
  $("render-mesh").value = "file";
  Object.assign(app.state.view, { mesh: "file", az: 35, el: 25, dist });
  updateExports();
  schedule("render", updateRender, 0);
}

// -- downloads -----------------------------------------------------------------------------

// `send()`: the request, resolving to `call`'s answer
async function download(name, send) {
  const status = $("download-status");
  status.textContent = "";
  try {
    const { response } = await send();
    const blob = await response.blob();
    const head = new Uint8Array(await blob.slice(0, 4).arrayBuffer());
    app.lastDownload = { name, size: blob.size, type: blob.type, magic: Array.from(head) };
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = name;
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 60000);
  } catch (err) {
    const where = err.fieldErrors ? err.fieldErrors.map((e) => `${e.field ?? ""} ${e.message}`) : [err.message];
    status.textContent = `${name}: ${where.join("; ")}`;
  }
}

function setupExports() {
  const tabs = $("export-tabs");
  for (const [key, label] of [["json", "JSON"], ["curl", "curl"], ["python", "Python"], ["cli", "gabortex"], ["link", "Link"]]) {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = label;
    b.dataset.tab = key;
    b.setAttribute("aria-selected", String(key === app.exportTab));
    b.addEventListener("click", () => {
      app.exportTab = key;
      for (const t of tabs.children) t.setAttribute("aria-selected", String(t === b));
      $("export-text").value = app.exports[key];
    });
    tabs.append(b);
  }
  $("copy").addEventListener("click", async () => {
    const text = $("export-text").value;
    try {
      await navigator.clipboard.writeText(text);
    } catch {
      $("export-text").select();
      document.execCommand("copy");
    }
  });
  const texture = (name, body) => download(name, () => call("/v1/texture", { body }));
  $("dl-png").addEventListener("click", () => texture("noise.png", textureBody("png", "flipbook", true)));
  $("dl-exr").addEventListener("click", () => texture("noise.exr", textureBody("exr", "flipbook")));
  $("dl-webp").addEventListener("click", () => texture("noise.webp", textureBody("png", "webp", true)));
  $("dl-glb").addEventListener("click", () => {
    const mesh = currentMesh();
    const params = { noise: noiseBody(), format: "glb", resolution: 512 };
    const accept = "model/gltf-binary";
    download(mesh.name.replace(/\.\w+$/, ".glb"), () => callMesh(mesh, "/v1/bake", params, { accept }));
  });
  $("reset").addEventListener("click", () => {
    app.state = { noise: { ...app.noiseDefaults }, texture: { ...app.textureDefaults }, view: defaultView() };
    writeControls();
    changedAll();
  });
}

// -- start ---------------------------------------------------------------------------------

function askForKey(message) {
  $("keybox").hidden = false;
  $("keyerr").textContent = apiKey() ? message : "";
  $("apikey").focus();
}

async function start() {
  let info;
  try {
    info = await getJSON("/v1/info");
  } catch (err) {
    if (err instanceof ProblemError && err.status === 401) {
      askForKey(err.message);
      return;
    }
    $("service").textContent = `service unreachable: ${err.message}`;
    return;
  }
  $("keybox").hidden = true;
  app.info = info;
  const doc = await getJSON("/openapi.json");
  app.schemas = doc.components.schemas;
  $("version").textContent = info.version;
  $("service").textContent = `${info.devices.join(", ")} · auth ${info.auth}${info.ready ? "" : " · loading kernels"}`;
  $("mesh-formats").textContent = info.mesh_formats.join(", ");
  $("mesh-file").accept = info.mesh_formats.map((f) => "." + f).join(",");
  for (const m of info.render_modes) {
    $("render-mode").append(new Option(m, m));
  }

  const noiseProps = structuredClone(app.schemas.NoiseParams.properties);
  noiseProps.type.enum = noiseProps.type.enum.filter((t) => info.noise_types.includes(t));
  const scale = app.schemas.Transform.properties.scale;
  noiseProps.transform = { ...scale, description: "Transform scale: one number or three (x,y,z)." };
  const texProps = structuredClone(app.schemas.TextureRequest.properties);
  // the page shows PNGs: the gradient's two channels are an EXR download's
  texProps.output.enum = texProps.output.enum.filter((o) => o !== "gradient");
  const onChange = () => changedAll();
  const limits = { impulses: info.limits.max_impulses, octaves: info.limits.max_octaves };
  app.controls = [
    ...buildControls($("noise-controls"), noiseProps, "noise.", { limits, onChange }),
    ...buildControls($("texture-controls"), texProps, "", { skip: ["noise", "format", "bit_depth", "animation"], onChange }),
  ];
  for (const [k, p] of Object.entries(noiseProps)) app.noiseDefaults[k] = k === "transform" ? null : p.default;
  for (const [k, p] of Object.entries(texProps)) {
    if (!["noise", "format", "bit_depth", "animation"].includes(k)) app.textureDefaults[k] = p.default;
  }
  const note = document.createElement("p");
  note.className = "note";
  note.textContent = `at most ${info.limits.max_image_pixels.toLocaleString("en")} pixels`;
  $("texture-controls").append(note);
  app.state = stateFromURL();
  writeControls();
  setupOrbit();
  setupExports();
  changedAll();
  document.body.dataset.ready = "true";
}

$("keyform").addEventListener("submit", (e) => {
  e.preventDefault();
  setApiKey($("apikey").value.trim());
  $("apikey").value = "";
  if (app.info) {
    $("keybox").hidden = true;
    changedAll();
  } else {
    start();
  }
});

start();
