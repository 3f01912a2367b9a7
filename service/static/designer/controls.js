// Controls made from the OpenAPI schema: one per property, with the schema's default,
// bounds and description, so that the page follows the service instead of copying it.

const LOG_SPAN = 64; // a log slider spans default / 64 .. default * 64 (within the bounds)

function bounds(prop) {
  const lo = prop.minimum ?? prop.exclusiveMinimum;
  const hi = prop.maximum ?? prop.exclusiveMaximum;
  return { lo, hi, openLo: prop.minimum === undefined && lo !== undefined };
}

// the schema of a nullable property (anyOf [X, null]) is X's
function nonNull(prop) {
  if (!prop.anyOf) return prop;
  const kinds = prop.anyOf.filter((p) => p.type !== "null");
  return kinds.length === 1 ? { ...prop, ...kinds[0], anyOf: undefined } : prop;
}

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null) continue;
    if (k === "dataset") Object.assign(e.dataset, v);
    else if (k in e && typeof v !== "string") e[k] = v;
    else e.setAttribute(k, v);
  }
  e.append(...children);
  return e;
}

// A slider's position <-> value, linear or logarithmic.
function sliderMap(prop, limit) {
  let { lo, hi, openLo } = bounds(prop);
  if (limit !== undefined) hi = Math.min(hi ?? limit, limit);
  const d = prop.default;
  const wide = openLo && hi / Math.max(d, 1e-9) > 16;
  if (prop.type === "integer") {
    return { lo, hi, step: 1, toValue: (s) => Math.round(s), toSlider: (v) => v };
  }
  if (wide) {
    const a = Math.log(Math.max(d / LOG_SPAN, lo || d / LOG_SPAN));
    const b = Math.log(Math.min(d * LOG_SPAN, hi));
    return {
      lo: 0, hi: 1000, step: 1,
      toValue: (s) => Number(Math.exp(a + ((b - a) * s) / 1000).toPrecision(4)),
      toSlider: (v) => Math.round((1000 * (Math.log(v) - a)) / (b - a)),
    };
  }
  const step = (hi - lo) / 1000;
  const first = openLo ? lo + step : lo;
  return {
    lo: first, hi, step,
    toValue: (s) => Number(Number(s).toPrecision(4)),
    toSlider: (v) => v,
  };
}

// A number list typed as "a" or "a,b,c"; null when empty, the text itself when unreadable
// (so that the service, not the page, says what is wrong with it).
export function parseNumbers(text) {
  const t = text.trim();
  if (!t) return null;
  const parts = t.split(/[\s,]+/).map(Number);
  if (parts.some((x) => !Number.isFinite(x))) return t;
  return parts.length === 1 ? parts[0] : parts;
}

const formatNumbers = (v) => (v === null || v === undefined ? "" : [v].flat().join(","));

// One control for `prop` at `path`; `get()` reads its value, `set(v)` shows one.
function makeControl(path, name, prop, limit) {
  prop = nonNull(prop);
  const id = "ctl-" + path.replace(/\./g, "-");
  const label = el("label", { for: id, title: prop.description || name }, name);
  const err = el("div", { class: "err", dataset: { errorFor: path } });
  const box = el("div", { class: "ctl", dataset: { path }, title: prop.description || "" });
  let get, set, inputs;
  if (prop.enum) {
    const select = el("select", { id });
    for (const v of prop.enum) select.append(el("option", { value: String(v) }, String(v)));
    const numeric = prop.type === "integer" || prop.type === "number";
    get = () => (numeric ? Number(select.value) : select.value);
    set = (v) => (select.value = String(v));
    box.append(label, el("div", { class: "wide" }, select), err);
    inputs = [select];
  } else if (prop.type === "boolean") {
    const check = el("input", { id, type: "checkbox" });
    get = () => check.checked;
    set = (v) => (check.checked = Boolean(v));
    box.append(label, check, el("span"), err);
    inputs = [check];
  } else if (prop.type === "array" && prop.items?.type === "number" && prop.minItems === prop.maxItems) {
    const parts = Array.from({ length: prop.minItems }, (_, k) =>
      el("input", { id: k ? `${id}-${k}` : id, type: "number", step: "any", dataset: { index: k } }),
    );
    // all empty: left out (a vector with no default, like drift)
    get = () =>
      parts.every((p) => p.value === "") ? null : parts.map((p) => (p.value === "" ? p.value : Number(p.value)));
    set = (v) => parts.forEach((p, k) => (p.value = v?.[k] ?? ""));
    box.append(label, el("div", { class: "wide" }, ...parts), err);
    inputs = parts;
  } else if ((prop.type === "number" || prop.type === "integer") && !prop.anyOf) {
    const map = sliderMap(prop, limit);
    const number = el("input", { id, type: "number", step: "any" });
    const { lo, hi } = bounds(prop);
    if (lo !== undefined) number.dataset.min = lo;
    if (hi !== undefined) number.dataset.max = Math.min(hi, limit ?? hi);
    const open = bounds(prop).openLo ? "(" : "[";
    number.title = `${prop.description || name} ${open}${lo ?? "-inf"}, ${number.dataset.max ?? "inf"}]`;
    const span = map.hi - map.lo;
    const withSlider = map.hi !== undefined && (prop.type === "integer" ? span <= 64 : span < 1e7);
    const slider = withSlider
      ? el("input", { type: "range", min: map.lo, max: map.hi, step: map.step, "aria-label": name })
      : null;
    get = () => (number.value === "" ? undefined : Number(number.value));
    set = (v) => {
      number.value = v ?? "";
      if (slider && v !== undefined && v !== null) slider.value = map.toSlider(v);
    };
    if (slider) {
      slider.addEventListener("input", () => {
        number.value = map.toValue(Number(slider.value));
        number.dispatchEvent(new Event("input", { bubbles: true }));
      });
      box.append(label, slider, number, err);
    } else {
      box.append(label, el("div", { class: "wide" }, number), err);
    }
    inputs = [number];
  } else {
    // a number or a list of numbers, or nothing (period, scale, tile_size)
    const text = el("input", { id, type: "text", placeholder: "none", spellcheck: false });
    get = () => parseNumbers(text.value);
    set = (v) => (text.value = formatNumbers(v));
    box.append(label, el("div", { class: "wide" }, text), err);
    inputs = [text];
  }
  return { path, box, get, set, inputs, err, default: prop.default ?? null };
}

// Controls for `props` (an OpenAPI object's properties) under `prefix`, in `container`.
// `limits` caps bounds by the service's settings (e.g. impulses by max_impulses);
// `onChange()` fires on every edit.
export function buildControls(container, props, prefix, { skip = [], limits = {}, onChange }) {
  const controls = [];
  for (const [name, prop] of Object.entries(props)) {
    if (skip.includes(name)) continue;
    const c = makeControl(prefix + name, name, prop, limits[name]);
    for (const input of c.inputs) {
      input.addEventListener(input.type === "checkbox" || input.tagName === "SELECT" ? "change" : "input", onChange);
    }
    container.append(c.box);
    controls.push(c);
  }
  return controls;
}

// Messages beside the controls they name; the rest are returned for the view to show.
export function showFieldErrors(controls, errorsBySource) {
  const byControl = new Map(controls.map((c) => [c, []]));
  const unplaced = [];
  for (const [source, errors] of Object.entries(errorsBySource)) {
    for (const e of errors) {
      const c = controlFor(controls, e.field);
      if (c) byControl.get(c).push(e.message);
      else unplaced.push({ source, ...e });
    }
  }
  for (const [c, messages] of byControl) {
    c.err.textContent = [...new Set(messages)].join("; ");
    c.box.classList.toggle("invalid", messages.length > 0);
  }
  return unplaced;
}

// the control a field path names: itself, the nearest parent, or the only child
export function controlFor(controls, field) {
  if (!field) return null;
  let best = null;
  for (const c of controls) {
    if (field === c.path || field.startsWith(c.path + ".")) {
      if (!best || c.path.length > best.path.length) best = c;
    }
  }
  if (best) return best;
  const children = controls.filter((c) => c.path.startsWith(field + "."));
  return children.length === 1 ? children[0] : null;
}
