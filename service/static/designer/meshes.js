// The built-in meshes, made here as OBJ text, and the bounds of a dropped OBJ/OFF, so that
// the orbit camera knows what to circle.

// A unit UV sphere (latitude-longitude grid) with texture coordinates.
export function sphereOBJ(rings = 32, segments = 64) {
  const lines = ["# gabortex designer: unit sphere"];
  for (let i = 0; i <= rings; i++) {
    const theta = (Math.PI * i) / rings;
    for (let j = 0; j <= segments; j++) {
      const phi = (2 * Math.PI * j) / segments;
      const x = Math.sin(theta) * Math.cos(phi);
      const y = Math.cos(theta);
      const z = -Math.sin(theta) * Math.sin(phi);
      lines.push(`v ${x.toFixed(6)} ${y.toFixed(6)} ${z.toFixed(6)}`);
      lines.push(`vt ${(j / segments).toFixed(6)} ${(1 - i / rings).toFixed(6)}`);
    }
  }
  const row = segments + 1;
  for (let i = 0; i < rings; i++) {
    for (let j = 0; j < segments; j++) {
      const a = i * row + j + 1;
      const b = a + row;
      // poles: one triangle per quad (the other would be degenerate)
      if (i !== 0) lines.push(`f ${a}/${a} ${b}/${b} ${a + 1}/${a + 1}`);
      if (i !== rings - 1) lines.push(`f ${a + 1}/${a + 1} ${b}/${b} ${b + 1}/${b + 1}`);
    }
  }
  return lines.join("\n") + "\n";
}

// A square ground plane y = 0 of half-size `half`, reaching to the horizon from a low eye.
export function planeOBJ(half = 2000) {
  const h = half;
  return [
    "# gabortex designer: ground plane",
    `v ${-h} 0 ${-h}`, `v ${h} 0 ${-h}`, `v ${h} 0 ${h}`, `v ${-h} 0 ${h}`,
    "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1",
    "f 4/4 3/3 2/2", "f 4/4 2/2 1/1", "",
  ].join("\n");
}

// Bounding box {min, max} of the vertices of OBJ or ASCII OFF text; null when none are read.
export function textBounds(text, format) {
  const min = [Infinity, Infinity, Infinity];
  const max = [-Infinity, -Infinity, -Infinity];
  const take = (x, y, z) => {
    const p = [x, y, z];
    if (!p.every(Number.isFinite)) return;
    for (let k = 0; k < 3; k++) {
      min[k] = Math.min(min[k], p[k]);
      max[k] = Math.max(max[k], p[k]);
    }
  };
  if (format === "obj") {
    for (const m of text.matchAll(/^v\s+(\S+)\s+(\S+)\s+(\S+)/gm)) take(+m[1], +m[2], +m[3]);
  } else if (format === "off") {
    const rows = text.split("\n").map((s) => s.split("#")[0].trim()).filter(Boolean);
    const head = rows[0].replace(/^OFF/, "").trim();
    const counts = (head || rows[1]).split(/\s+/).map(Number);
    const first = head ? 1 : 2;
    for (let i = first; i < first + counts[0] && i < rows.length; i++) {
      const [x, y, z] = rows[i].split(/\s+/).map(Number);
      take(x, y, z);
    }
  }
  return Number.isFinite(min[0]) ? { min, max } : null;
}

// Bounding box of an STL file, binary (84-byte header, 50 bytes a triangle) or ASCII.
export function stlBounds(buffer) {
  const view = new DataView(buffer);
  const n = buffer.byteLength >= 84 ? view.getUint32(80, true) : -1;
  if (n >= 0 && buffer.byteLength === 84 + 50 * n) {
    const min = [Infinity, Infinity, Infinity];
    const max = [-Infinity, -Infinity, -Infinity];
    for (let t = 0; t < n; t++) {
      for (let v = 0; v < 3; v++) {
        for (let k = 0; k < 3; k++) {
          const x = view.getFloat32(84 + 50 * t + 12 + 12 * v + 4 * k, true);
          if (!Number.isFinite(x)) continue;
          min[k] = Math.min(min[k], x);
          max[k] = Math.max(max[k], x);
        }
      }
    }
    return Number.isFinite(min[0]) ? { min, max } : null;
  }
  const text = new TextDecoder().decode(buffer);
  return textBounds(text.replace(/^\s*vertex\s+/gm, "v "), "obj");
}
