// Copies the viewer's one dependency (uPlot's ES module build and its stylesheet) from
// node_modules into vendor/, the folder the page imports it from. The server serves web/ as
// static files, so nothing is fetched from the internet when the page loads.
import { copyFileSync, mkdirSync, existsSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const web = join(dirname(fileURLToPath(import.meta.url)), "..");
const files = [
  ["node_modules/uplot/dist/uPlot.esm.js", "vendor/uPlot.esm.js"],
  ["node_modules/uplot/dist/uPlot.min.css", "vendor/uPlot.min.css"],
  ["node_modules/uplot/LICENSE", "vendor/uPlot.LICENSE"],
];
mkdirSync(join(web, "vendor"), { recursive: true });
for (const [from, to] of files) {
  const src = join(web, from);
  if (!existsSync(src)) {
    console.error(`vendor: ${from} is missing; run "npm ci" in web/ first`);
    process.exit(1);
  }
  copyFileSync(src, join(web, to));
}
console.log(`vendor: copied ${files.length} files of uPlot into web/vendor/`);
