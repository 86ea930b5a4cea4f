// Builds the viewer into one folder parasightd can serve: index.html, style.css, viewer.js (the
// TypeScript bundled with three.js and protobufjs by esbuild) and parasight.proto (the schema the
// page parses at run time, so page and daemon share one definition).
//   node build.mjs [--out DIR]     (default: dist/ here)
import { build } from "esbuild";
import { copyFileSync, mkdirSync } from "node:fs";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const at = process.argv.indexOf("--out");
const out = resolve(at > 0 ? process.argv[at + 1] : join(here, "dist"));
mkdirSync(out, { recursive: true });
await build({
  entryPoints: [join(here, "src", "main.ts")],
  bundle: true,
  minify: true,
  sourcemap: false,
  target: "es2020",
  format: "iife",
  outfile: join(out, "viewer.js"),
  logLevel: "warning",
});
copyFileSync(join(here, "index.html"), join(out, "index.html"));
copyFileSync(join(here, "style.css"), join(out, "style.css"));
copyFileSync(join(here, "..", "..", "proto", "parasight.proto"), join(out, "parasight.proto"));
console.log(`viewer built in ${out}`);
