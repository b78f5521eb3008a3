// The web map in Debian's Chromium, driven by playwright-core. Started by
// tests/tests/it/web_map.rs, which runs the servers and the simulated
// wearers and passes them in RETROLOC_WEB (JSON). This script asks that
// test for actions on stdout (`{"ask": "freeze"}`) and waits for a line on
// stdin; it reports its figures as one `{"result": …}` line, and fails
// (exit 1) on the first check that does not hold.
import { chromium } from "playwright-core";
import { createInterface } from "node:readline";
import { mkdirSync } from "node:fs";

const cfg = JSON.parse(process.env.RETROLOC_WEB);
const out = cfg.out_dir;
mkdirSync(out, { recursive: true });
const lines = createInterface({ input: process.stdin })[Symbol.asyncIterator]();

async function ask(what) {
  console.log(JSON.stringify({ ask: what }));
  const answer = await lines.next();
  if (answer.done || answer.value.trim() !== "ok") throw new Error(`the test did not do ${what}`);
}

function check(ok, what) {
  if (!ok) throw new Error(`check failed: ${what}`);
}

const result = { console_errors: [] };
// While a wrong token is tried on purpose, its 401 is expected.
let refusalsExpected = false;
const browser = await chromium.launch({
  executablePath: cfg.chromium,
  args: [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
  ],
});

async function newPage(viewport) {
  const context = await browser.newContext({ viewport });
  const page = await context.newPage();
  page.on("console", (m) => {
    if (m.type() !== "error") return;
    if (refusalsExpected && /status of 401/.test(m.text())) return;
    result.console_errors.push(m.text());
  });
  page.on("pageerror", (e) => result.console_errors.push(`page error: ${e.message}`));
  return page;
}

/** `drawn` (container pixels) in page pixels, as screenshots have them. */
const onPage = (page, drawn) =>
  page.evaluate((d) => {
    const r = document.getElementById("map").getBoundingClientRect();
    return d.map((p) => ({ ...p, x: p.x + r.left, y: p.y + r.top }));
  }, drawn);

const waitFor = (page, fn, arg, timeout = 15000) => page.waitForFunction(fn, arg, { timeout, polling: 50 });

try {
  // 1. The demo's building: sign in through the form.
  const page = await newPage({ width: 1280, height: 800 });
  await page.goto(`${cfg.demo.url}/`);
  await page.fill("#signin-token", cfg.demo.read);
  await page.click("#signin-form button");
  await waitFor(page, (n) => window.retroloc.status === "live" && window.retroloc.drawn.length === n, cfg.demo.users);
  check(!page.url().includes(cfg.demo.read), "the token is not in the page's URL");

  // 2. The dots move: two screenshots a second apart, each with the dots'
  // places read before and after it alike (a fix drawn between the read and
  // the shot would put a dot elsewhere than where the test looks).
  const still = async (path) => {
    for (let i = 0; i < 20; i += 1) {
      const before = await page.evaluate(() => JSON.stringify(window.retroloc.drawn));
      await page.screenshot({ path });
      const after = await page.evaluate(() => JSON.stringify(window.retroloc.drawn));
      if (before === after) return JSON.parse(after);
    }
    throw new Error("the dots never held still through a screenshot");
  };
  const drawn1 = await still(`${out}/move-1.png`);
  await page.waitForTimeout(1000);
  const drawn2 = await still(`${out}/move-2.png`);
  result.move = { before: await onPage(page, drawn1), after: await onPage(page, drawn2) };

  // 3. Each dot where its user's last fix is, by the map's own projection.
  // Once the stream is frozen the last fixes still have to cross the feed
  // (slow on a loaded machine): the dots are compared with the current
  // fixes until they agree or 10 s pass, and the last comparison counts.
  await ask("freeze");
  const placedNow = () => page.evaluate(async ({ building, token }) => {
    const res = await fetch(`/v1/buildings/${building}/fixes`, { headers: { Authorization: `Bearer ${token}` } });
    const fixes = (await res.json()).fixes.filter((f) => f.position_m && f.floor.id === window.retroloc.floor);
    return fixes.map((f) => {
      const want = window.retroloc.project(f.position_m[0], f.position_m[1]);
      const got = window.retroloc.drawn.find((d) => d.user === f.user);
      return { user: f.user, want, got };
    });
  }, { building: cfg.demo.building, token: cfg.demo.read });
  const drawnAll = (placed) => placed.length === cfg.demo.users && placed.every((p) => p.got);
  const worst = (placed) => Math.max(0, ...placed.filter((p) => p.got).map((p) => Math.hypot(p.got.x - p.want.x, p.got.y - p.want.y)));
  let placed = await placedNow();
  for (let waited = 0; waited < 10000 && !(drawnAll(placed) && worst(placed) <= 2); waited += 250) {
    await page.waitForTimeout(250);
    placed = await placedNow();
  }
  await page.screenshot({ path: `${out}/frozen.png` });
  check(placed.length === cfg.demo.users, `${cfg.demo.users} users on the floor (got ${placed.length})`);
  check(placed.every((p) => p.got), "every user with a fix is drawn");
  result.position_error_px = worst(placed);
  result.frozen = await onPage(page, placed.map((p) => ({ user: p.user, x: p.want.x, y: p.want.y })));
  // With no new fix for over 3 s every user turns grey, in the list too.
  await waitFor(page, () => window.retroloc.drawn.every((d) => d.stale), null, 8000);
  check((await page.$$("#user-rows tr.stale")).length === cfg.demo.users, "stale users are grey in the list");
  // The zone's occupancy counts every user in it.
  const zones = await page.$$eval("#zone-rows tr", (rows) => rows.map((r) => [...r.cells].map((c) => c.textContent)));
  result.zones = zones;
  check(zones.length > 0 && zones.some((z) => Number(z[2]) === cfg.demo.users), `the zone holds the ${cfg.demo.users} users (${JSON.stringify(zones)})`);
  // Zoomed in, the markers' IDs are drawn; zoomed out they are not.
  const idsShown = () => page.$$eval(".marker-id", (ls) => ls.filter((l) => getComputedStyle(l).display !== "none").length);
  const idsFar = await idsShown();
  for (let i = 0; i < 6; i++) await page.click(".leaflet-control-zoom-in");
  await page.waitForTimeout(300);
  const idsNear = await idsShown();
  check(idsFar === 0 && idsNear > 0, `marker IDs appear when zoomed in (${idsFar} far, ${idsNear} near)`);
  await page.screenshot({ path: `${out}/zoomed.png` });
  for (let i = 0; i < 6; i++) await page.click(".leaflet-control-zoom-out");
  await ask("thaw");

  // 4. A dropped feed reconnects by itself.
  const before = await page.evaluate(() => window.retroloc.connects);
  const t0 = Date.now();
  await ask("drop");
  await waitFor(page, () => window.retroloc.status === "down", null);
  await waitFor(page, (n) => window.retroloc.status === "live" && window.retroloc.connects > n, before);
  result.reconnect_ms = Date.now() - t0;
  const seq0 = await page.evaluate(() => Math.max(...window.retroloc.fixes().map((f) => f.capture_ms)));
  await waitFor(page, (s) => Math.max(...window.retroloc.fixes().map((f) => f.capture_ms)) > s, seq0);

  // 5. The admin uploads a floor plan (SVG) and pushes a second map
  // version with one marker moved 5 cm: the page draws the plan under the
  // markers, and its inspector names the move.
  const admin = { Authorization: `Bearer ${cfg.demo.admin}` };
  const base = `${cfg.demo.url}/v1/buildings/${cfg.demo.building}`;
  const map = await (await fetch(`${base}/map`, { headers: admin })).json();
  const floor = map.floors[0];
  const xs = floor.markers.map((m) => m.position_m[0]);
  const ys = floor.markers.map((m) => m.position_m[1]);
  const [x0, x1, y0, y1] = [Math.min(...xs) - 0.4, Math.max(...xs) + 0.4, Math.min(...ys) - 0.4, Math.max(...ys) + 0.4];
  const mPerPx = (x1 - x0) / 400;
  const h = Math.round((y1 - y0) / mPerPx);
  const svg = `<svg xmlns="http://www.w3.org/2000/svg" width="400" height="${h}">` +
    `<rect x="4" y="4" width="392" height="${h - 8}" fill="#fff8e1" stroke="#8d6e63" stroke-width="8"/>` +
    `<line x1="200" y1="4" x2="200" y2="${Math.round(h / 3)}" stroke="#8d6e63" stroke-width="5"/></svg>`;
  const put = await fetch(`${base}/floors/${floor.id}/plan?m_per_px=${mPerPx}&x_m=${x0}&y_m=${y1}`, {
    method: "PUT",
    headers: { ...admin, "Content-Type": "image/svg+xml" },
    body: svg,
  });
  check(put.status === 201, `the plan is stored (${put.status} ${await put.text()})`);
  floor.markers[0].position_m[0] += 0.05;
  const moved = floor.markers[0].id;
  const push = await fetch(`${base}/map`, {
    method: "PUT",
    headers: { ...admin, "Content-Type": "application/json" },
    body: JSON.stringify(map),
  });
  check(push.status === 201, `version 2 is pushed (${push.status})`);
  await waitFor(page, () => window.retroloc.mapVersion === 2, null);
  await waitFor(page, () => {
    const img = document.querySelector("img.plan-image");
    return img && img.complete && img.naturalWidth > 0;
  }, null);
  result.plan = await page.evaluate(() => {
    const r = document.querySelector("img.plan-image").getBoundingClientRect();
    return { left: r.left, top: r.top, width: r.width, height: r.height };
  });
  const corner = await page.evaluate(([x, y]) => window.retroloc.project(x, y), [x0, y1]);
  const mapBox = await page.evaluate(() => document.getElementById("map").getBoundingClientRect().toJSON());
  result.plan_corner_error_px = Math.hypot(result.plan.left - (corner.x + mapBox.left), result.plan.top - (corner.y + mapBox.top));
  check(result.plan_corner_error_px <= 2, `the plan's corner is where its placement puts it (${result.plan_corner_error_px.toFixed(2)} px off)`);
  await page.screenshot({ path: `${out}/desktop.png` });
  await page.click('.tabs button[data-tab="inspect"]');
  await page.waitForSelector("#inspect button");
  await page.click("#inspect button");
  await page.waitForSelector("#inspect li");
  // The diff and the warnings arrive by separate requests: wait for both.
  await waitFor(page, () => {
    const text = document.getElementById("inspect").textContent;
    return text.includes("Markers moved (1)") && text.includes("fixes counted");
  }, null);
  result.inspector = await page.textContent("#inspect");
  check(result.inspector.includes("Markers moved (1)") && result.inspector.includes(`${moved} on ${floor.id}: 50.0 mm`),
    `the inspector names marker ${moved} moved 50.0 mm`);
  check(result.inspector.includes("fixes counted"), "the inspector shows the server's warnings");
  await page.screenshot({ path: `${out}/inspector.png` });

  // The floor's coverage on the map: the server's grid, to scale, one
  // square a point coloured by its count.
  await page.check("#coverage-toggle");
  await waitFor(page, () => {
    const img = document.querySelector("img.coverage-image");
    return window.retroloc.coverage && img && img.complete && img.naturalWidth > 0 &&
      /at least 3/.test(document.getElementById("inspect").textContent);
  }, null);
  const read = { Authorization: `Bearer ${cfg.demo.read}` };
  const covRes = await fetch(`${base}/floors/${floor.id}/coverage`, { headers: read });
  check(covRes.status === 200, `the coverage is served (${covRes.status})`);
  const cov = await covRes.json();
  const shown = await page.evaluate(() => window.retroloc.coverage);
  check(shown.map_version === 2 && JSON.stringify(shown.counts) === JSON.stringify(cov.counts),
    `the page draws the latest map's coverage (version ${shown.map_version})`);
  const covImg = await page.evaluate(() => {
    const img = document.querySelector("img.coverage-image");
    const r = img.getBoundingClientRect();
    const canvas = document.createElement("canvas");
    canvas.width = img.naturalWidth;
    canvas.height = img.naturalHeight;
    const ctx = canvas.getContext("2d");
    ctx.drawImage(img, 0, 0);
    const pixels = Array.from(ctx.getImageData(0, 0, canvas.width, canvas.height).data);
    return { left: r.left, top: r.top, right: r.right, bottom: r.bottom, width: img.naturalWidth, height: img.naturalHeight, pixels };
  });
  check(covImg.width === cov.columns && covImg.height === cov.rows,
    `one image pixel a grid point (${covImg.width} x ${covImg.height} for ${cov.columns} x ${cov.rows})`);
  const colours = [[211, 47, 47], [245, 124, 0], [251, 192, 45], [56, 142, 60]];
  let wrong = 0;
  for (let r = 0; r < cov.rows; r += 1) {
    for (let c = 0; c < cov.columns; c += 1) {
      const want = colours[Math.min(cov.counts[r * cov.columns + c], 3)];
      const o = ((cov.rows - 1 - r) * cov.columns + c) * 4;
      if (want.some((v, k) => Math.abs(covImg.pixels[o + k] - v) > 2)) wrong += 1;
    }
  }
  check(wrong === 0, `every grid point has its count's colour (${wrong} do not)`);
  check(cov.counts.some((n) => n >= 3) && cov.counts.includes(0), "the demo hall's coverage has both ends");
  const half = cov.step_m / 2;
  const [cx0, cy0] = cov.area_m;
  const cx1 = cx0 + (cov.columns - 1) * cov.step_m;
  const cy1 = cy0 + (cov.rows - 1) * cov.step_m;
  const topLeft = await page.evaluate(([x, y]) => window.retroloc.project(x, y), [cx0 - half, cy1 + half]);
  const bottomRight = await page.evaluate(([x, y]) => window.retroloc.project(x, y), [cx1 + half, cy0 - half]);
  result.coverage_corner_error_px = Math.max(
    Math.hypot(covImg.left - (topLeft.x + mapBox.left), covImg.top - (topLeft.y + mapBox.top)),
    Math.hypot(covImg.right - (bottomRight.x + mapBox.left), covImg.bottom - (bottomRight.y + mapBox.top)),
  );
  check(result.coverage_corner_error_px <= 2,
    `the coverage lies where its grid is on the floor (${result.coverage_corner_error_px.toFixed(2)} px off)`);
  const twoOrMore = `${(100 * cov.share_at_least[1]).toFixed(1)} % at least 2`;
  check((await page.textContent("#inspect")).includes(twoOrMore), `the inspector prints "${twoOrMore}"`);
  result.coverage_share_at_least = cov.share_at_least;
  await page.screenshot({ path: `${out}/coverage.png` });
  await page.uncheck("#coverage-toggle");
  await waitFor(page, () => !document.querySelector("img.coverage-image") && !window.retroloc.coverage, null);
  await page.click('.tabs button[data-tab="users"]');

  // 6. The screenshot for a phone.
  const phone = await newPage({ width: 390, height: 844 });
  await phone.goto(`${cfg.demo.url}/#token=${cfg.demo.read}`);
  await waitFor(phone, (n) => window.retroloc.status === "live" && window.retroloc.drawn.length === n, cfg.demo.users);
  check(!phone.url().includes("token"), "the fragment's token is taken out of the address");
  await phone.waitForSelector("#user-rows tr");
  await phone.screenshot({ path: `${out}/phone.png` });
  await phone.context().close();

  // 7. A revoked token: the page says so.
  await ask("revoke");
  await waitFor(page, () => !document.getElementById("signin").hidden, null);
  result.revoked_message = await page.textContent("#signin-message");
  check(/revoked/.test(result.revoked_message), `the sign-in page says the token was revoked ("${result.revoked_message}")`);
  refusalsExpected = true;
  await page.fill("#signin-token", "rlt_wrong");
  await page.click("#signin-form button");
  await waitFor(page, () => /not accepted/.test(document.getElementById("signin-message").textContent), null);
  refusalsExpected = false;
  await page.context().close();

  // 8. Two floors: the switch shows the other floor's users only.
  const floors = await newPage({ width: 1280, height: 800 });
  await floors.goto(`${cfg.floors.url}/#token=${cfg.floors.read}`);
  await waitFor(floors, (n) => window.retroloc.status === "live" && window.retroloc.fixes().length === n, cfg.floors.users.length);
  const onFloor = async (floor) => {
    await floors.click(`#floors button[data-floor="${floor}"]`);
    await waitFor(floors, (f) => window.retroloc.floor === f, floor);
    await floors.waitForTimeout(300);
    return floors.evaluate(() => ({
      drawn: window.retroloc.drawn.map((d) => d.user).sort(),
      fixes: window.retroloc.fixes().map((f) => ({ user: f.user, floor: f.floor && f.floor.id })),
      label: document.querySelector("#floors button.active").textContent,
    }));
  };
  result.floors = {};
  for (const floor of cfg.floors.floor_ids) {
    const seen = await onFloor(floor);
    const want = seen.fixes.filter((f) => f.floor === floor).map((f) => f.user).sort();
    check(JSON.stringify(seen.drawn) === JSON.stringify(want), `floor ${floor} draws ${want} (drew ${seen.drawn})`);
    check(want.length > 0, `floor ${floor} has users`);
    check(seen.label === `${floor} (${want.length})`, `the ${floor} button counts its users ("${seen.label}")`);
    result.floors[floor] = { drawn: seen.drawn, button: seen.label };
    await floors.screenshot({ path: `${out}/floor-${floor}.png` });
  }
  await floors.context().close();

  // 9. A thousand users: frames per second while their fixes stream in.
  const load = await newPage({ width: 1280, height: 800 });
  await load.goto(`${cfg.load.url}/#token=${cfg.load.read}`);
  await waitFor(load, (n) => window.retroloc.status === "live" && window.retroloc.drawn.length >= n, cfg.load.users, 60000);
  const fps = await load.evaluate(async () => {
    const f0 = window.retroloc.frames;
    const n0 = window.retroloc.fixes().reduce((s, f) => s + f.capture_ms, 0);
    const t0 = performance.now();
    const times = [];
    let last = t0;
    await new Promise((done) => {
      const tick = (t) => {
        times.push(t - last);
        last = t;
        if (t - t0 < 5000) requestAnimationFrame(tick);
        else done();
      };
      requestAnimationFrame(tick);
    });
    const seconds = (performance.now() - t0) / 1000;
    times.sort((a, b) => a - b);
    return {
      fps: (window.retroloc.frames - f0) / seconds,
      p95_frame_ms: times[Math.floor(times.length * 0.95)],
      drawn: window.retroloc.drawn.length,
      moved: window.retroloc.fixes().reduce((s, f) => s + f.capture_ms, 0) !== n0,
      skipped: window.retroloc.skipped,
    };
  });
  await load.screenshot({ path: `${out}/load-1000.png` });
  result.load = fps;
  await load.context().close();
  check(result.console_errors.length === 0, `no console errors (${result.console_errors.join(" | ")})`);
  console.log(JSON.stringify({ result }));
} catch (e) {
  console.log(JSON.stringify({ failed: e.message, result }));
  process.exitCode = 1;
} finally {
  await browser.close();
  process.exit(process.exitCode || 0);
}
