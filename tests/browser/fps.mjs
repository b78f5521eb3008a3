// Frames per second of the web map at URL (signed in by its #token=) with
// at least 1,000 users drawn, over SECONDS: node fps.mjs URL [SECONDS].
// Prints one JSON line: fps, feed messages a second, the page's time in
// JSON.parse a second, the mean time of one draw of the users' canvas.
import { chromium } from "playwright-core";
const [url, seconds] = [process.argv[2], Number(process.argv[3] || 10)];
const browser = await chromium.launch({ executablePath: process.env.RETROLOC_CHROMIUM || "/usr/bin/chromium", args: ["--no-sandbox","--disable-gpu","--disable-quic","--no-first-run","--disable-background-networking","--disable-component-update","--disable-sync"] });
const page = await browser.newPage({ viewport: { width: 1280, height: 800 } });
page.on("pageerror", e => console.log("pageerror", e.message));
await page.goto(url);
await page.waitForFunction(() => window.retroloc.status === "live" && window.retroloc.drawn.length >= 1000, null, { timeout: 60000 });
const r = await page.evaluate(async (s) => {
  const R = window.retroloc;
  const a = { f: R.frames, k: R.skipped, d: R.draws, dm: R.drawMs, m: R.messages, mm: R.messageMs, t: performance.now() };
  await new Promise(r => setTimeout(r, s * 1000));
  const secs = (performance.now() - a.t) / 1000;
  return { fps: (R.frames - a.f) / secs, skipped: R.skipped - a.k, messages_per_s: (R.messages - a.m) / secs,
    parse_ms_per_s: (R.messageMs - a.mm) / secs, draw_ms_mean: (R.drawMs - a.dm) / (R.draws - a.d), drawn: R.drawn.length };
}, seconds);
console.log(JSON.stringify(r));
await browser.close();
