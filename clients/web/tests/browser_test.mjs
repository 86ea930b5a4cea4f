// The viewer in a real browser (Debian's chromium, headless, driven by playwright-core) against a
// real parasightd on the synthetic camera:
//   1. the page connects and within 10 s shows >= 200 tracked features and a growing point cloud,
//      and both views draw something other than background;
//   2. "reset" makes the daemon start a new session whose map snapshot replaces the old map;
//   3. on an http: listener off loopback a wrong token is refused and the right one is let in.
// Screenshots of the page, the 2D and the 3D views are written to --artefacts.
//
//   node tests/browser_test.mjs --daemon build/daemon/parasightd --web-root build/clients/web/dist \
//        [--artefacts DIR] [--chromium /usr/bin/chromium]
// Exit 0 pass, 1 fail, 77 skipped (no chromium).
import { spawn } from "node:child_process";
import { existsSync, mkdirSync } from "node:fs";
import { join, resolve } from "node:path";

function arg(name, fallback) {
  const i = process.argv.indexOf(name);
  return i > 0 ? process.argv[i + 1] : fallback;
}
const daemon = arg("--daemon");
const webRoot = arg("--web-root");
const artefacts = resolve(arg("--artefacts", "test-artefacts/viewer"));
const chromiumPath = arg("--chromium", "/usr/bin/chromium");
if (!daemon || !webRoot) {
  console.error("usage: browser_test.mjs --daemon PATH --web-root DIR [--artefacts DIR] [--chromium PATH]");
  process.exit(2);
}
if (!existsSync(chromiumPath)) {
  console.log(`skipped: no chromium at ${chromiumPath} (apt-get install chromium)`);
  process.exit(77);
}
const { chromium } = await import("playwright-core");
mkdirSync(artefacts, { recursive: true });

let failures = 0;
const began = Date.now();
function check(ok, what) {
  console.log(`${ok ? "ok  " : "FAIL"} ${what} [${((Date.now() - began) / 1000).toFixed(1)} s]`);
  if (!ok) failures++;
}

// Starts parasightd and resolves with the http: address it reports once listening.
function startDaemon(listen, extra = []) {
  return new Promise((resolveStart, reject) => {
    const child = spawn(daemon, ["--listen", listen, "--web-root", webRoot,
      "--source", "synthetic:object?rate=realtime&frames=0", ...extra], { stdio: ["ignore", "ignore", "pipe"] });
    let log = "";
    const timer = setTimeout(() => reject(new Error("parasightd did not report its http listener:\n" + log)), 10000);
    child.stderr.on("data", (chunk) => {
      log += chunk;
      const m = /listening on http:(\S+):(\d+)/.exec(log);
      if (m) {
        clearTimeout(timer);
        resolveStart({ child, port: Number(m[2]), log: () => log });
      }
    });
    child.on("exit", (code) => reject(new Error(`parasightd exited with ${code}:\n${log}`)));
  });
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
async function waitFor(page, predicate, timeoutMs, arg) {
  try {
    await page.waitForFunction(predicate, arg, { timeout: timeoutMs, polling: 100 });
    return true;
  } catch {
    return false;
  }
}

// Pixels of a canvas that differ from its background colour (the 3D canvas keeps its drawing buffer).
async function drawnPixels(page, selector) {
  return page.evaluate((sel) => {
    const source = document.querySelector(sel);
    const copy = document.createElement("canvas");
    copy.width = source.width;
    copy.height = source.height;
    const g = copy.getContext("2d");
    g.drawImage(source, 0, 0);
    const d = g.getImageData(0, 0, copy.width, copy.height).data;
    const [r0, g0, b0] = [d[0], d[1], d[2]];
    let n = 0;
    for (let i = 0; i < d.length; i += 4) {
      if (Math.abs(d[i] - r0) + Math.abs(d[i + 1] - g0) + Math.abs(d[i + 2] - b0) > 30) n++;
    }
    return n;
  }, selector);
}

const browser = await chromium.launch({
  executablePath: chromiumPath,
  args: ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
});
const daemons = [];
try {
  // ---- 1. live view on loopback (no token) ----
  const local = await startDaemon("http:127.0.0.1:0");
  daemons.push(local.child);
  const page = await browser.newPage({ viewport: { width: 1400, height: 800 } });
  page.on("pageerror", (e) => check(false, "page error: " + e.message));
  const opened = Date.now();
  await page.goto(`http://127.0.0.1:${local.port}/`);
  const shown = await waitFor(page, () => window.parasight.connected && window.parasight.features >= 200 && window.parasight.points > 0, 10000);
  const seconds = (Date.now() - opened) / 1000;
  const first = await page.evaluate(() => ({ ...window.parasight }));
  check(shown, `connected, ${first.features} features and ${first.points} map points within ${seconds.toFixed(1)} s (>= 200 features and a map within 10 s)`);
  const grew = await waitFor(page, (n) => window.parasight.points > n, 10000, first.points);
  const second = await page.evaluate(() => ({ ...window.parasight }));
  check(grew, `the point cloud grows: ${first.points} -> ${second.points}`);
  await sleep(500);
  const pixels2d = await drawnPixels(page, "#tracks");
  const pixels3d = await drawnPixels(page, "#map canvas");
  check(pixels2d > 500, `the 2D view draws features (${pixels2d} pixels off background)`);
  check(pixels3d > 500, `the 3D view draws the map (${pixels3d} pixels off background)`);
  check(second.previews > 0, `camera images arrive on the preview stream (${second.previews})`);
  await page.screenshot({ path: join(artefacts, "viewer.png") });
  await page.locator("#tracks").screenshot({ path: join(artefacts, "viewer-2d.png") });
  await page.locator("#map").screenshot({ path: join(artefacts, "viewer-3d.png") });

  // ---- the timeline: the first version of the map has fewer points than the live one ----
  const versions = await page.evaluate(() => window.parasight.timelineVersions);
  check(versions >= 2, `the timeline holds ${versions} map versions`);
  if (versions >= 2) {
    await page.locator("#timeline").fill("1");  // after the first block
    const early = await page.evaluate(() => ({ ...window.parasight }));
    check(early.shownPoints > 0 && early.shownPoints < early.points,
      `scrubbed back to map v${early.shownVersion}: ${early.shownPoints} points (live: ${early.points})`);
    await page.locator("#map").screenshot({ path: join(artefacts, "viewer-timeline.png") });
    // The right end, read when it is set: the map may have grown since versions was read.
    await page.locator("#timeline").evaluate((slider) => {
      slider.value = slider.max;
      slider.dispatchEvent(new Event("input", { bubbles: true }));
    });
    check(await page.evaluate(() => document.getElementById("timeline-label").textContent) === "live", "back to the live map");
  }

  // ---- 2. through the lens: pick three map points, drag one; the camera follows ----
  await page.check("#lens");
  const canvasBox = await page.locator("#map canvas").boundingBox();
  const targets = await page.evaluate(() => {
    const v = window.parasightView;
    const chosen = [];
    for (const p of v.cloud) {
      const s = v.project(p);
      if (!s || s.x < 80 || s.y < 80 || s.x > v.renderer.domElement.clientWidth - 80 || s.y > v.renderer.domElement.clientHeight - 80) continue;
      if (chosen.every((c) => Math.hypot(c.s.x - s.x, c.s.y - s.y) > 120)) chosen.push({ p, s });
      if (chosen.length === 3) break;
    }
    return chosen;
  });
  check(targets.length === 3, `three map points to pick in view (${targets.length})`);
  if (targets.length === 3) {
    for (const t of targets) await page.mouse.click(canvasBox.x + t.s.x, canvasBox.y + t.s.y);
    const box = await page.locator("#map canvas").boundingBox();
    check(box.x === canvasBox.x && box.y === canvasBox.y && box.width === canvasBox.width && box.height === canvasBox.height,
      "the 3D view keeps its place and size while the page's text changes");
    check(await page.evaluate(() => window.parasightView.pickedCount) === 3, "three points picked");
    // What was picked (the map point nearest each click) and where it is on screen now.
    const picked = await page.evaluate(() => window.parasightView.picked.map((p) => ({ p, s: window.parasightView.project(p) })));
    const solvesBefore = await page.evaluate(() => window.parasight.solves);
    const drag = picked[2].s, goal = { x: drag.x + 40, y: drag.y + 25 };
    await page.mouse.move(canvasBox.x + drag.x, canvasBox.y + drag.y);
    await page.mouse.down();
    for (let i = 1; i <= 30; i++) {
      await page.mouse.move(canvasBox.x + drag.x + (goal.x - drag.x) * i / 30, canvasBox.y + drag.y + (goal.y - drag.y) * i / 30);
      await sleep(15);
    }
    await sleep(300);  // the last answer
    await page.mouse.up();
    const after = await page.evaluate((ts) => {
      const v = window.parasightView;
      return { solves: window.parasight.solves, last: window.parasight.lastSolve, ms: [...window.parasight.solveMs],
               at: ts.map((t) => v.project(t.p)) };
    }, picked);
    const solves = after.solves - solvesBefore;
    const ms = after.ms.slice(-solves).sort((a, b) => a - b);
    const median = ms.length ? ms[Math.floor(ms.length / 2)] : NaN;
    const draggedError = Math.hypot(after.at[2].x - goal.x, after.at[2].y - goal.y);
    const pinnedError = Math.max(...[0, 1].map((i) => Math.hypot(after.at[i].x - picked[i].s.x, after.at[i].y - picked[i].s.y)));
    check(solves >= 5 && after.last && after.last.reached, `the drag was solved ${solves} times, the last in ${after.last?.iterations} ` +
      `iterations to ${after.last?.maxErrorPx.toFixed(3)} px (median round trip ${median.toFixed(1)} ms, ${(1000 / median).toFixed(0)} solves/s)`);
    check(draggedError < 1.0 && pinnedError < 1.0, `the dragged point follows the mouse (${draggedError.toFixed(2)} px off) ` +
      `and the pinned ones stay (${pinnedError.toFixed(2)} px)`);
    // The rate a user sees is the solve's round trip. On a loaded machine (two cores shared by the
    // daemon's tracking and mapping and a software-rendering browser) the socket and the two event
    // loops alone can take longer than 33 ms; an empty request measured now is the peer that says
    // whether the solver or the machine sets the rate.
    const empty = [];
    for (let i = 0; i < 30; i++) empty.push(await page.evaluate(() => window.parasightEmptyRoundTrip()));
    empty.sort((a, b) => a - b);
    const emptyMedian = empty[Math.floor(empty.length / 2)];
    check(1000 / median >= 30 || median <= 1.5 * emptyMedian + 2,
      `at least 30 solves a second (${(1000 / median).toFixed(0)}), or a solve's round trip within 1.5x + 2 ms of an ` +
      `empty request's (${median.toFixed(1)} ms against ${emptyMedian.toFixed(1)} ms)`);
    await page.locator("#map").screenshot({ path: join(artefacts, "viewer-through-the-lens.png") });
  }
  // ---- 3. a keyframed path: two views, the picked points as control points, played and exported ----
  await page.click("#add-keyframe");
  await page.evaluate(() => {
    // A second view: the current one turned 20 degrees about the map's vertical, through the API
    // the lens control uses (cam_from_world in the map's frame).
    const v = window.parasightView.virtualCamera();
    const a = 20 * Math.PI / 180, c = Math.cos(a / 2), s = Math.sin(a / 2);
    const q = v.rotation;  // q' = q * (rotation about y)
    const r = { w: q.w * c - q.y * s, x: q.x * c - q.z * s, y: q.y * c + q.w * s, z: q.z * c + q.x * s };
    window.parasightView.applySolvedView({ rotation: r, translation: v.translation }, v.intrinsics.fy);
  });
  await page.click("#add-keyframe");
  await page.click("#play-path");
  const played = await waitFor(page, () => window.parasight.pathFrames === 61 && window.parasight.pathPlayedFrames === 61, 10000);
  const pathState = await page.evaluate(() => ({ ...window.parasight }));
  check(played, `a path of ${pathState.pathFrames} frames through 2 keyframes was built and played ` +
    `(control points within ${pathState.pathTraceErrorPx.toFixed(3)} px of their lines)`);
  const downloads = [];
  page.on("download", (d) => downloads.push(d));
  await page.click("#export-path");
  await sleep(1000);
  const names = downloads.map((d) => d.suggestedFilename()).sort();
  check(names.join(",") === "path.json,path.tum", `export downloads ${names.join(", ")}`);
  for (const d of downloads) await d.saveAs(join(artefacts, d.suggestedFilename()));
  await page.uncheck("#lens");

  // ---- 4. reset: a new session, its (smaller) map replaces the old one ----
  const before = await page.evaluate(() => ({ session: window.parasight.welcome.sessionId, points: window.parasight.points, snapshots: window.parasight.snapshots }));
  await page.click("#reset");
  const clicked = Date.now();
  const replaced = await waitFor(page, (b) => window.parasight.sessionId !== b.session && window.parasight.snapshots > b.snapshots &&
    window.parasight.lastSnapshotPoints < b.points, 10000, before);
  const after = await page.evaluate(() => ({ ...window.parasight }));
  check(replaced, `reset: session ${before.session} -> ${after.sessionId}, map snapshot of ${after.lastSnapshotPoints} points ` +
    `replaces ${before.points} (${((Date.now() - clicked) / 1000).toFixed(1)} s)`);
  if (!replaced) console.log(local.log().split("\n").slice(-12).join("\n"));
  await page.close();

  // ---- 5. off loopback: the token is required ----
  const remote = await startDaemon("http:0.0.0.0:0", ["--token", "s3cret-token"]);
  daemons.push(remote.child);
  const wrong = await browser.newPage();
  await wrong.goto(`http://127.0.0.1:${remote.port}/#token=wrong`);
  const refused = await waitFor(wrong, () => window.parasight.error.startsWith("ERROR_UNAUTHENTICATED"), 10000);
  check(refused && !(await wrong.evaluate(() => window.parasight.connected)), "a wrong token on a non-loopback listener is refused");
  await wrong.close();
  const right = await browser.newPage();
  await right.goto(`http://127.0.0.1:${remote.port}/#token=s3cret-token`);
  check(await waitFor(right, () => window.parasight.connected, 10000), "the right token is let in");
  await right.close();
  check(!remote.log().includes("s3cret-token"), "the token appears in no daemon log line");
} catch (e) {
  check(false, String(e));
} finally {
  await browser.close();
  for (const d of daemons) d.kill("SIGTERM");
}
console.log(failures === 0 ? "PASS" : `${failures} check(s) failed`);
process.exit(failures === 0 ? 0 : 1);
