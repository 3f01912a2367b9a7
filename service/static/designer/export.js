// The page's parameters out of the page: JSON, curl, Python (gabortex_client) and the
// `gabortex` command line, each making the texture the page shows.

const shellQuote = (s) => "'" + String(s).replace(/'/g, "'\\''") + "'";

// body: the /v1/texture request the page sends; origin: this service's URL
export function textureExports(body, origin, { keyed }) {
  const json = JSON.stringify(body);
  const auth = keyed ? ` \\\n  -H "authorization: Bearer $GABORTEX_API_KEY"` : "";
  // a PNG MIP chain is a zip of one PNG a level (the CLI unpacks it into a folder)
  const image = body.format === "exr" ? "exr" : "png";
  const ext = body.animation === "webp" ? "webp" : image === "png" && body.mipmaps ? "zip" : image;
  const curl =
    `curl -sS --fail-with-body ${shellQuote(origin + "/v1/texture")}${auth} \\\n` +
    `  -H 'content-type: application/json' \\\n  -d ${shellQuote(json)} \\\n  -o noise.${ext}`;

  const { noise = {}, ...rest } = body;
  const kwargs = Object.entries(rest).map(([k, v]) => `        ${k}=${pyValue(v)},`);
  const python = [
    "from gabortex_client import Client",
    "",
    `noise = ${pyValue(noise)}`,
    `with Client(${pyValue(origin)}) as gt:  # the key: $GABORTEX_API_KEY or api_key=`,
    "    image = gt.texture(",
    "        noise,",
    ...kwargs,
    "    )",
    `open("noise.${ext}", "wb").write(image)`,
    "",
  ].join("\n");

  const cli = ["gabortex", "--url", shellQuote(origin), "texture", "-o", `noise.${body.animation === "webp" ? "webp" : image}`];
  if (Object.keys(noise).length) cli.push("--noise", shellQuote(JSON.stringify(noise)));
  if (rest.width !== undefined || rest.height !== undefined) {
    cli.push("--size", `${rest.width ?? 256}x${rest.height ?? 256}`);
  }
  // --extent=... so that a negative first number is not read as an option
  if (rest.extent) cli.push(`--extent=${rest.extent.join(",")}`);
  if (rest.tileable) cli.push("--tileable");
  if (rest.mipmaps) cli.push("--mipmaps");
  if (rest.bit_depth) cli.push("--bit-depth", String(rest.bit_depth));
  if (rest.output) cli.push("--noise-output", rest.output);
  if (rest.strength !== undefined) cli.push("--strength", String(rest.strength));
  if (rest.frames !== undefined) cli.push("--frames", String(rest.frames));
  if (rest.animation === "flipbook") cli.push("--flipbook");
  return {
    json: JSON.stringify(body, null, 2),
    curl,
    python,
    cli: cli.join(" ") + "\n",
  };
}

// JSON values as Python literals
export function pyValue(v) {
  if (v === null || v === undefined) return "None";
  if (v === true) return "True";
  if (v === false) return "False";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : String(v);
  if (typeof v === "string") return JSON.stringify(v);
  if (Array.isArray(v)) return "[" + v.map(pyValue).join(", ") + "]";
  return "{" + Object.entries(v).map(([k, x]) => `${JSON.stringify(k)}: ${pyValue(x)}`).join(", ") + "}";
}
