// Opens fleet logs (or a live Foxglove WebSocket) in the prebuilt Foxglove Studio web app in headless
// Chromium and reports, as JSON on stdout, what the viewer itself says: its Problems list, plus
// screenshots of the whole page and of the 3D panel (tests/test_viewer.py checks their pixels).
//
//   node viewer/check.mjs SPEC.json
//
// SPEC: {"out": DIR, "chromium": PATH, "items": [{"name": N, "log": FILE | "ws": URL, "layout": FILE,
//        "time": RFC3339 (optional), "wait_s": S (the longest to wait for the panel to be drawn)}]}
import fs from "node:fs";
import http from "node:http";
import path from "node:path";
import { fileURLToPath } from "node:url";

import { chromium } from "playwright-core";

const here = path.dirname(fileURLToPath(import.meta.url));
const modules = path.join(here, "node_modules");
const TYPES = { ".html": "text/html", ".js": "text/javascript", ".json": "application/json", ".wasm": "application/wasm",
  ".png": "image/png", ".ttf": "font/ttf", ".mcap": "application/octet-stream" };

function routes(spec) {
  const files = { "/": path.join(here, "index.html"), "/main.js": path.join(here, "main.js"),
    "/vendor/react.js": path.join(modules, "react/umd/react.production.min.js"),
    "/vendor/react-dom.js": path.join(modules, "react-dom/umd/react-dom.production.min.js") };
  spec.items.forEach((item, i) => {
    if (item.log) files[`/logs/${i}.mcap`] = item.log;
    if (item.layout) files[`/layouts/${i}.json`] = item.layout;
  });
  return files;
}

function resolve(files, url) {
  const p = decodeURIComponent(new URL(url, "http://x").pathname);
  if (files[p]) return files[p];
  if (p.startsWith("/app/")) {
    const f = path.join(modules, "@foxglove/studio-base/assets", path.basename(p));
    return fs.existsSync(f) ? f : undefined;
  }
  return undefined;
}

function serve(files) {
  // current.held: while set, a promise that requests for a log wait on (see drawn)
  const current = { layout: undefined, held: undefined };
  const server = http.createServer(async (req, res) => {
    if (current.held && req.url.startsWith("/logs/")) await current.held;
    const f = req.url === "/layout.json" ? current.layout : resolve(files, req.url);
    if (!f || !fs.existsSync(f)) {
      res.writeHead(404).end();
      return;
    }
    const size = fs.statSync(f).size;
    const headers = { "Content-Type": TYPES[path.extname(f)] ?? "application/octet-stream", "Accept-Ranges": "bytes",
      "Access-Control-Allow-Origin": "*" };
    const m = /bytes=(\d+)-(\d*)/.exec(req.headers.range ?? "");
    if (m) {
      const start = Number(m[1]);
      const end = m[2] ? Math.min(Number(m[2]), size - 1) : size - 1;
      res.writeHead(206, { ...headers, "Content-Range": `bytes ${start}-${end}/${size}`, "Content-Length": end - start + 1 });
      fs.createReadStream(f, { start, end }).pipe(res);
      return;
    }
    res.writeHead(200, { ...headers, "Content-Length": size });
    fs.createReadStream(f).pipe(res);
  });
  return new Promise((ok) => server.listen(0, "127.0.0.1", () => ok({ server, current })));
}

async function problems(page) {
  const tab = page.getByRole("tab", { name: /Problems/ });
  if ((await tab.count()) === 0) return { problems: ["viewer: no Problems tab (data source sidebar not shown)"] };
  await tab.first().click();
  await page.waitForTimeout(500);
  const none = await page.getByText("No problems found").count();
  if (none > 0) return { problems: [] };
  const items = await page.locator("li").allInnerTexts();
  return { problems: items.map((s) => s.trim()).filter(Boolean) };
}

async function panelShot(page, file) {
  const canvas = page.locator("canvas").first();
  const target = (await canvas.count()) > 0 ? canvas : page;
  return target.screenshot({ path: file });
}

// foxglove-sdk names the Foxglove WebSocket protocol "foxglove.sdk.v1"; Studio 1.48 asks for its former
// name "foxglove.websocket.v1" (the same protocol: Foxglove says only the name changed) and checks the
// name the server picked. This alias, run in the page before the app, offers both names and reports the
// old one back, in the worker the app opens its socket from. Current Foxglove and Lichtblick need none.
function aliasSubprotocol() {
  const OLD = "foxglove.websocket.v1";
  const NEW = "foxglove.sdk.v1";
  const NativeWorker = self.Worker;
  self.Worker = class extends NativeWorker {
    postMessage(msg, ...rest) {
      const protocols = msg?.type === "open" ? msg.data?.protocols : undefined;
      if (Array.isArray(protocols) && protocols.includes(OLD)) msg = { ...msg, data: { ...msg.data, protocols: [NEW, OLD] } };
      return super.postMessage(msg, ...rest);
    }
    set onmessage(fn) {
      super.onmessage = (ev) => fn(ev.data?.type === "open" && ev.data.protocol === NEW
        ? new MessageEvent("message", { data: { ...ev.data, protocol: OLD } }) : ev);
    }
    get onmessage() { return super.onmessage; }
  };
}

// Waits until the 3D panel shows the data, not for a fixed time. The first shot is of the panel drawn
// empty: for a log, the server holds the log's bytes until that shot is taken (current.held). A log has
// settled once three shots in a row are one picture that is not the empty one (paused at the requested
// time). A live run keeps moving: it has been drawn once four shots in a row each differ from the one
// before and from the first. If the panel never settles within wait_s, it is taken as it is (the test then
// fails on its pixels). Returns how long it took [s] (null: it never settled) and how many shots.
async function drawn(page, item, release) {
  const t0 = Date.now();
  const limit = t0 + (item.wait_s ?? 15) * 1000;
  const canvas = page.locator("canvas").first();
  const need = item.ws ? 4 : 3;
  let first;
  const shots = [];
  try {
    while (Date.now() < limit) {
      // a canvas not yet laid out (no size, or still moving) cannot be shot: try again
      const shot = (await canvas.count()) === 0 ? undefined
        : await canvas.screenshot({ timeout: 5000 }).catch(() => undefined);
      if (shot === undefined) { await page.waitForTimeout(200); continue; }
      if (first === undefined) { first = shot; release(); continue; }
      shots.push(shot);
      const last = shots.slice(-need);
      if (last.length === need && last.every((s) => !s.equals(first))
          && (item.ws ? last.every((s, k) => k === 0 || !s.equals(last[k - 1])) : last.every((s) => s.equals(last[0]))))
        return { settled_s: (Date.now() - t0) / 1000, shots: shots.length };
      await page.waitForTimeout(200);
    }
    return { settled_s: null, shots: shots.length };
  } finally {
    release();
  }
}

async function checkItem(browser, base, current, item, i, out) {
  current.layout = item.layout;
  let release;
  current.held = new Promise((ok) => { release = ok; });
  const ctx = await browser.newContext({ viewport: { width: 1600, height: 1000 } });
  if (item.ws) await ctx.addInitScript(aliasSubprotocol);
  const page = await ctx.newPage();
  const consoleErrors = [];
  page.on("console", (m) => { if (m.type() === "error") consoleErrors.push(m.text()); });
  page.on("response", (r) => { if (r.status() >= 400) consoleErrors.push(`HTTP ${r.status()} ${r.url()}`); });
  const params = new URLSearchParams({ layoutId: "fleet" });
  if (item.log) { params.set("ds", "remote-file"); params.set("ds.url", `${base}/logs/${i}.mcap`); }
  if (item.ws) { params.set("ds", "foxglove-websocket"); params.set("ds.url", item.ws); }
  if (item.time) params.set("time", item.time);
  await page.goto(`${base}/?${params}`);
  const settled = await drawn(page, item, release);
  const found = await problems(page);
  await page.keyboard.press("Escape");
  // the app's first-run hint ("Open settings to configure topics and layers") would cover the 3D panel
  await page.evaluate(() => document.querySelectorAll("[role=tooltip]").forEach((e) => e.remove()));
  const name = item.name ?? `item${i}`;
  const whole = path.join(out, `${name}.page.png`);
  await page.screenshot({ path: whole });
  const shot = path.join(out, `${name}.3d.png`);
  await panelShot(page, shot);
  await ctx.close();
  return { name, ...found, page_png: whole, panel_png: shot, ...settled,
    console_errors: consoleErrors.slice(0, 20) };
}

const spec = JSON.parse(fs.readFileSync(process.argv[2], "utf8"));
fs.mkdirSync(spec.out, { recursive: true });
const { server, current } = await serve(routes(spec));
const base = `http://127.0.0.1:${server.address().port}`;
const browser = await chromium.launch({
  executablePath: spec.chromium ?? "/usr/bin/chromium",
  args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"],
});
try {
  const results = [];
  for (const [i, item] of spec.items.entries()) results.push(await checkItem(browser, base, current, item, i, spec.out));
  process.stdout.write(JSON.stringify({ results }, null, 1) + "\n");
} finally {
  await browser.close();
  server.close();
}
