// What a connected browser viewer costs parasightd: the same synthetic session (frames as fast as
// they are tracked, --exit-when-done) timed with no viewer and with one headless chromium viewer
// that was open and connected before the session started, alternating, in one process. Reports the
// daemon's frames per second in each and their ratio (the viewer's WebSocket, the preview JPEGs,
// the protocol serialization; the browser itself runs on the same two cores here, with software
// GL, so this is an upper bound on the cost), and with a WebSocket client that subscribes to every
// stream the viewer does but renders nothing (Node's WebSocket): the daemon's own share of the cost.
//
//   node bench/viewer_cost.mjs [--daemon build/daemon/parasightd] [--parasight build/clients/parasight/parasight]
//        [--web-root build/clients/web/dist] [--runs 3] [--frames 300] [--settle 3] [--chromium /usr/bin/chromium]
//        [--gpu-compositing]
import { spawn } from "node:child_process";
import { existsSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";

const root = resolve(dirname(fileURLToPath(import.meta.url)), "..");
function arg(name, fallback) {
  const i = process.argv.indexOf(name);
  return i > 0 ? process.argv[i + 1] : fallback;
}
const daemon = arg("--daemon", join(root, "build", "daemon", "parasightd"));
const parasight = arg("--parasight", join(root, "build", "clients", "parasight", "parasight"));
const settle = Number(arg("--settle", "3"));
const webRoot = arg("--web-root", join(root, "build", "clients", "web", "dist"));
const runs = Number(arg("--runs", "3"));
const frames = Number(arg("--frames", "300"));
const chromiumPath = arg("--chromium", "/usr/bin/chromium");
if (!existsSync(chromiumPath)) {
  console.log(`skipped: no chromium at ${chromiumPath}`);
  process.exit(77);
}
const modules = join(root, "clients", "web", "node_modules");
const { chromium } = await import(join(modules, "playwright-core", "index.mjs"));
const protobuf = (await import(join(modules, "protobufjs", "index.js"))).default;
const schema = protobuf.loadSync(join(root, "proto", "parasight.proto"));
const Envelope = schema.lookupType("parasight.v1.Envelope");
const Stream = schema.lookupEnum("parasight.v1.Stream").values;

// A viewer without a page: Hello, Subscribe to what the viewer subscribes to, count the bytes.
function socketViewer(port) {
  const ws = new WebSocket(`ws://127.0.0.1:${port}/ws`, "parasight.v1");
  ws.binaryType = "arraybuffer";
  const stats = { messages: 0, bytes: 0, previews: 0, close: () => ws.close() };
  ws.onopen = () => {
    ws.send(Envelope.encode(Envelope.create({ hello: { version: { major: 1, minor: 2 }, clientName: "viewer_cost" } })).finish());
    ws.send(Envelope.encode(Envelope.create({ subscribe: { streams: [Stream.STREAM_POSES, Stream.STREAM_TRACKS, Stream.STREAM_MAP,
      Stream.STREAM_STATS, Stream.STREAM_EVENTS, Stream.STREAM_PREVIEW], decimation: 2 } })).finish());
  };
  ws.onmessage = (e) => {
    stats.messages++;
    stats.bytes += e.data.byteLength;
    if (Envelope.decode(new Uint8Array(e.data)).preview) stats.previews++;
  };
  ws.onerror = () => {};
  return stats;
}

// One daemon run. It starts without a session; with `browser`, a page is opened on its viewer and
// given `settle` seconds to load (its WebGL context, shaders and first snapshot) and connect (with
// "socket", a socketViewer instead); then the session is started (`parasight session start`), so
// what is timed is the daemon with a viewer already watching, as a user has it.
// Resolves with the seconds from the session's start to the daemon's exit and the frames it reported.
function run(browser) {
  return new Promise((done, fail) => {
    let started = Date.now();
    const control = join(tmpdir(), `viewer_cost_${process.pid}.sock`);
    const child = spawn(daemon, ["--listen", "http:127.0.0.1:0", "--listen", `unix:${control}`, "--web-root", webRoot,
      "--exit-when-done", "--no-start", "--source", `synthetic:object?frames=${frames}`], { stdio: ["ignore", "ignore", "pipe"] });
    let log = "", page = null, opened = false;
    const start = () => {
      started = Date.now();
      const session = spawn(parasight, ["session", "start", "--socket", control], { stdio: "ignore" });
      session.on("exit", (code) => { if (code !== 0) fail(new Error(`parasight session start exited ${code}`)); });
    };
    child.stderr.on("data", async (chunk) => {
      log += chunk;
      const m = /listening on http:\S+:(\d+)/.exec(log);
      if (!m || opened || !log.includes(`unix:${control}`)) return;
      opened = true;
      if (browser === "socket") {
        page = socketViewer(Number(m[1]));
      } else if (browser) {
        page = await browser.newPage({ viewport: { width: 1400, height: 800 } });
        await page.goto(`http://127.0.0.1:${m[1]}/`).catch(() => {});
        await page.waitForFunction(() => window.parasight?.connected, null, { timeout: 30000 }).catch(() => {});
      }
      setTimeout(start, browser ? settle * 1000 : 0);
    });
    child.on("exit", async (code) => {
      const seconds = (Date.now() - started) / 1000;
      let previews = 0;
      if (browser === "socket" && page) {
        previews = page.previews;
        page.close();
      } else if (page) {
        previews = await page.evaluate(() => window.parasight?.previews ?? 0).catch(() => 0);
        await page.close().catch(() => {});
      }
      const tracked = /stopped after (\d+) frames/.exec(log);
      if (code !== 0 || !tracked) fail(new Error(`parasightd exited ${code}:\n${log}`));
      else done({ seconds, frames: Number(tracked[1]), previews });
    });
  });
}

// WebGL through SwiftShader (no GPU here) and the page composited in software, as Chrome does on
// a machine whose GPU it cannot use; compositing through SwiftShader as well (--gpu-compositing)
// redraws the whole page in software GL on every change and costs several times more.
const browser = await chromium.launch({
  executablePath: chromiumPath,
  args: ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    ...(process.argv.includes("--gpu-compositing") ? [] : ["--disable-gpu-compositing"])],
});
const without = [], withPage = [], withSocket = [];
for (let i = 0; i < runs; i++) {
  const a = await run(null);
  const b = await run(browser);
  const c = await run("socket");
  without.push(a.frames / a.seconds);
  withPage.push(b.frames / b.seconds);
  withSocket.push(c.frames / c.seconds);
  console.log(`run ${i + 1}: ${(a.frames / a.seconds).toFixed(1)} fps alone; ${(b.frames / b.seconds).toFixed(1)} fps with a chromium ` +
    `viewer (${b.previews} previews shown); ${(c.frames / c.seconds).toFixed(1)} fps with a non-rendering WebSocket viewer ` +
    `(${c.previews} previews)`);
}
await browser.close();
const median = (v) => [...v].sort((x, y) => x - y)[Math.floor(v.length / 2)];
const base = median(without);
console.log(`median fps: ${base.toFixed(1)} alone; ${median(withPage).toFixed(1)} with chromium on the same cores ` +
  `(ratio ${(median(withPage) / base).toFixed(3)}); ${median(withSocket).toFixed(1)} with the daemon's own cost only ` +
  `(ratio ${(median(withSocket) / base).toFixed(3)})`);
