// Bundles src/main.ts into one minified IIFE next to the viewer's index.html.
import { build } from "esbuild";
import { fileURLToPath } from "node:url";

const root = fileURLToPath(new URL(".", import.meta.url));
await build({
  entryPoints: [`${root}src/main.ts`],
  outfile: `${root}../lightslab/viewer/static/viewer.js`,
  bundle: true,
  minify: true,
  sourcemap: true,
  format: "iife",
  target: ["es2020"],
  logLevel: "info",
});
