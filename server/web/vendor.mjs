// Copies the pinned JavaScript dependencies the web map uses from
// node_modules (after `npm ci`) into vendor/, which the server embeds.
// `node vendor.mjs --check` instead fails if vendor/ differs from them.
import { readFileSync, writeFileSync, existsSync } from "node:fs";

const FILES = [
  ["node_modules/leaflet/dist/leaflet.js", "vendor/leaflet.js"],
  ["node_modules/leaflet/dist/leaflet.css", "vendor/leaflet.css"],
  ["node_modules/leaflet/LICENSE", "vendor/LICENSE-leaflet"],
];

const check = process.argv.includes("--check");
let bad = 0;
for (const [from, to] of FILES) {
  if (!existsSync(from)) {
    console.error(`${from} is missing: run npm ci in server/web first`);
    process.exit(2);
  }
  const want = readFileSync(from);
  if (check) {
    if (!existsSync(to) || !readFileSync(to).equals(want)) {
      console.error(`${to} differs from ${from} (the locked version): run node vendor.mjs`);
      bad++;
    }
  } else {
    writeFileSync(to, want);
  }
}
if (bad) process.exit(1);
console.log(check ? "vendor/ matches package-lock.json" : "vendor/ written");
