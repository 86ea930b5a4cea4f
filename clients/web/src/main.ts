// The parasight viewer: connects to the daemon that served it over a WebSocket carrying the
// parasight.v1 protocol, subscribes to poses, tracks, the map, stats and events, and shows the
// tracked features (2D), the map with its keyframes and the live camera (3D) and the daemon's state.
//
// The token for a daemon off loopback is read from the page's fragment (#token=...), which the
// browser never sends to the server, so it does not appear in any request line or log.
import { MapView, PoseLike, cameraInWorld } from "./map_view";
import { Protocol, Envelope, num, key, PROTOCOL_MAJOR, PROTOCOL_MINOR } from "./protocol";

interface TrackedPoint { x: number; y: number; confidence: number; resumed: boolean; age: number }

// What the page knows, exposed as window.parasight for scripts and tests.
const state = {
  connected: false,
  welcome: null as null | { serverName: string; sessionId: string; sourceUri: string },
  error: "",
  sessionId: "",
  snapshots: 0,          // whole maps received (on subscribing, after a reset, after falling behind)
  lastSnapshotPoints: 0,
  frames: 0,             // track batches received (every other frame: the subscription decimates)
  previews: 0,           // camera images received
  features: 0,
  poseStatus: "",
  poses: 0,              // poses received (every other frame)
  points: 0,
  cameras: 0,
  mapVersion: 0,
  blocksAccepted: 0,
  blocksRefused: 0,
  fps: 0,
  latencyP99: 0,
  lastEvent: "",
  solves: 0,             // through-the-lens solves answered
  lastSolve: null as null | { iterations: number; maxErrorPx: number; reached: boolean; ms: number },
  solveMs: [] as number[],  // round trip of each solve (the newest 200)
  pathKeyframes: 0,
  pathFrames: 0,         // frames of the last path built
  pathTraceErrorPx: 0,
  pathPlayedFrames: 0,   // frames shown by the last play
  timelineVersions: 0,   // map versions the timeline can show
  shownVersion: 0,       // the version shown while scrubbing
  shownPoints: 0,
};
(window as any).parasight = state;

const $ = (id: string) => document.getElementById(id)!;
const mapPoints: PointMap = new Map();
const mapCameras: CameraMap = new Map();
let tracks = new Map<string, TrackedPoint>();
const lostMarks: { x: number; y: number; frame: number }[] = [];
let imageSize = { width: 640, height: 480 };
let mapDirty = false;
let liveSegment = 0;  // the map segment of the newest live pose: the one the 3D view shows
let latestPose: any = null;
let tracksChanged = false;
// The page's frame clock: what the daemon sends (tracks at the camera's rate, the map, the live
// camera, the status) is drawn this many times a second, all in one task so that the browser
// composites the page once per tick. Without a GPU every composite goes through software GL, and
// a viewer on the daemon's own machine would take the CPU the tracker needs.
const viewerFps = 5;  // the preview stream's rate: the image under the features changes no faster
const statusFps = 1;
let ticks = 0;
let previewImage: ImageBitmap | null = null;
const lensRequests = new Map<number, number>();  // solve_view request id -> when it was sent
let protocol: Protocol;
let socket: WebSocket | null = null;
let requestId = 1;
const history = { fps: [] as number[], features: [] as number[], latency: [] as number[] };

const view = new MapView($("map"));
(window as any).parasightView = view;  // for scripts and the browser test (project, pickedCount)

function tokenFromFragment(): string {
  const m = /(?:^|[#&])token=([^&]*)/.exec(location.hash);
  return m ? decodeURIComponent(m[1]) : "";
}

function send(message: Envelope) {
  if (socket && socket.readyState === WebSocket.OPEN) socket.send(protocol.encode(message));
}

function control(request: object) {
  send({ controlRequest: { requestId: requestId++, ...request } } as Envelope);
}

// The round trip of a request that costs the daemon nothing (list_sources), in milliseconds: what
// the socket, the daemon's loop and this page's own event loop add to every reply. Scripts and the
// browser test compare a through-the-lens solve's round trip with it.
const pings = new Map<number, () => void>();
function emptyRoundTrip(): Promise<number> {
  const id = requestId++;
  const sent = performance.now();
  return new Promise((resolve) => {
    pings.set(id, () => resolve(performance.now() - sent));
    send({ controlRequest: { requestId: id, listSources: {} } } as Envelope);
  });
}
(window as any).parasightEmptyRoundTrip = emptyRoundTrip;

function connect() {
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  socket = new WebSocket(`${scheme}//${location.host}/ws`, "parasight.v1");
  socket.binaryType = "arraybuffer";
  socket.onopen = () => {
    send({ hello: { version: { major: PROTOCOL_MAJOR, minor: PROTOCOL_MINOR }, clientName: "parasight viewer", token: tokenFromFragment() } });
  };
  socket.onmessage = (e) => receive(protocol.decode(e.data as ArrayBuffer));
  socket.onclose = (e) => {
    state.connected = false;
    setStatus(state.error ? `disconnected: ${state.error}` : `disconnected (${e.code}); retrying`);
    // A refused token is not retried (it would only be refused again).
    if (!state.error.startsWith("ERROR_UNAUTHENTICATED")) setTimeout(connect, 2000);
  };
}

function receive(m: Envelope) {
  if (m.welcome) {
    state.connected = true;
    state.error = "";
    state.welcome = { serverName: m.welcome.serverName ?? "", sessionId: m.welcome.sessionId ?? "", sourceUri: m.welcome.sourceUri ?? "" };
    state.sessionId = state.welcome.sessionId;
    const streams = ["STREAM_POSES", "STREAM_TRACKS", "STREAM_MAP", "STREAM_STATS", "STREAM_EVENTS", "STREAM_PREVIEW"].map((s) => protocol.enumValue("Stream", s));
    // Every other pose and track batch (15 a second from a 30 fps camera, twice what the page
    // draws); the daemon adds the skipped batches' lost and re-found features to the next one.
    send({ subscribe: { streams, decimation: 2 } } as Envelope);
    setStatus(`connected to ${state.welcome.serverName}`);
  } else if (m.trackBatch) {
    onTracks(m.trackBatch);
  } else if (m.framePose) {
    onPose(m.framePose);
  } else if (m.mapDelta) {
    onMapDelta(m.mapDelta);
  } else if (m.mapSnapshot) {
    onSnapshot(m.mapSnapshot);
  } else if (m.preview) {
    onPreview(m.preview);
  } else if (m.stats) {
    onStats(m.stats);
  } else if (m.event) {
    onEvent(m.event);
  } else if (m.error && lensRequests.has(num(m.error.requestId))) {
    lensRequests.delete(num(m.error.requestId));
    state.lastEvent = `camera control: ${m.error.message}`;
    view.solveAnswered();
  } else if (m.error) {
    state.error = `${protocol.enumName("ErrorCode", m.error.code ?? 0)}: ${m.error.message ?? ""}`;
    setStatus(state.error);
  } else if (m.controlReply && m.controlReply.cameraPath) {
    onCameraPath(m.controlReply.cameraPath);
  } else if (m.controlReply && m.controlReply.solvedView) {
    const r = m.controlReply;
    const sent = lensRequests.get(num(r.requestId));
    lensRequests.delete(num(r.requestId));
    const v = r.solvedView;
    view.applySolvedView(v.camFromWorld ?? {}, v.fy ?? 0);
    state.solves++;
    state.lastSolve = { iterations: v.iterations ?? 0, maxErrorPx: v.maxErrorPx ?? 0, reached: !!v.reached,
      ms: sent ? performance.now() - sent : 0 };
    state.solveMs.push(state.lastSolve.ms);
    if (state.solveMs.length > 200) state.solveMs.shift();
    view.solveAnswered();
  } else if (m.controlReply && pings.has(num(m.controlReply.requestId))) {
    const done = pings.get(num(m.controlReply.requestId))!;
    pings.delete(num(m.controlReply.requestId));
    done();
  } else if (m.controlReply) {
    const r = m.controlReply;
    if (r.session) state.sessionId = r.session.sessionId ?? state.sessionId;
    if (r.session) setStatus(`session ${r.session.sessionId} ${r.session.running ? "running" : "stopped"} (${r.session.sourceUri})`);
    if (r.sources) {
      const list = $("sources") as HTMLSelectElement;
      list.innerHTML = "";
      for (const s of r.sources.sources ?? []) {
        const o = document.createElement("option");
        o.value = s.uri;
        o.textContent = `${s.uri} — ${s.name}`;
        list.appendChild(o);
      }
    }
  }
}

function onTracks(batch: any) {
  state.frames++;
  const resumed = new Set<string>((batch.resumed ?? []).map(key));
  const next = new Map<string, TrackedPoint>();
  for (const p of batch.points ?? []) {
    const id = key(p.featureId);
    const before = tracks.get(id);
    next.set(id, { x: p.x, y: p.y, confidence: p.confidence, resumed: resumed.has(id) || (before?.resumed ?? false), age: (before?.age ?? 0) + 1 });
  }
  const frame = num(batch.frameId);
  for (const id of (batch.lost ?? []).map(key)) {
    const last = tracks.get(id);
    if (last) lostMarks.push({ x: last.x, y: last.y, frame });
  }
  while (lostMarks.length > 0 && frame - lostMarks[0].frame > 10) lostMarks.shift();
  tracks = next;
  state.features = next.size;
  history.features.push(next.size);
  tracksChanged = true;
}

function onPreview(p: any) {
  state.previews++;
  if (p.sourceWidth) imageSize = { width: p.sourceWidth, height: p.sourceHeight };
  createImageBitmap(new Blob([p.jpeg], { type: "image/jpeg" })).then((bitmap) => {
    previewImage?.close();
    previewImage = bitmap;
  }).catch(() => { /* a bad JPEG: keep the previous image */ });
}

function onPose(pose: any) {
  state.poses++;
  // A map whose session went on in a new segment is in several worlds: the 3D view shows the one the
  // live pose is in (FramePose.segment).
  if ((pose.segment ?? 0) !== liveSegment) {
    liveSegment = pose.segment ?? 0;
    mapDirty = true;
  }
  state.poseStatus = protocol.enumName("PoseStatus", pose.status ?? 0);
  if (pose.intrinsics?.width) imageSize = { width: pose.intrinsics.width, height: pose.intrinsics.height };
  history.latency.push(pose.latencyMs ?? 0);
  latestPose = pose;
}

type PointMap = Map<string, { x: number; y: number; z: number; colour: number; segment: number }>;
type CameraMap = Map<string, { frame: number; pose: PoseLike; segment: number }>;

function applyPoints(list: any[], into: PointMap = mapPoints) {
  for (const p of list ?? []) {
    into.set(key(p.pointId), {
      x: p.position?.x ?? 0, y: p.position?.y ?? 0, z: p.position?.z ?? 0, colour: p.colourRgb ?? 0, segment: p.segment ?? 0,
    });
  }
}
function applyCameras(list: any[], into: CameraMap = mapCameras) {
  for (const c of list ?? []) into.set(key(c.frameId), { frame: num(c.frameId), pose: c.camFromWorld ?? {}, segment: c.segment ?? 0 });
}
// One MapDelta applied to a map (the live one, or one the timeline rebuilds).
function applyDelta(d: any, points: PointMap, cameras: CameraMap) {
  applyPoints(d.pointsAdded, points);
  applyPoints(d.pointsUpdated, points);
  for (const id of d.pointsRemoved ?? []) points.delete(key(id));
  applyCameras(d.camerasAdded, cameras);
  applyCameras(d.camerasUpdated, cameras);
  for (const id of d.camerasRemoved ?? []) cameras.delete(key(id));
}

// The timeline: the last snapshot and every delta since, so that the map as it stood after any
// block can be rebuilt (scrubbing); while the slider is not at its end the view shows that version
// and the live map keeps growing behind it.
let timelineBase: any = { points: [], cameras: [], version: 0 };
const timelineDeltas: any[] = [];
let scrubbedTo: number | null = null;  // index into timelineDeltas (-1: the base), null: live

function updateTimeline() {
  const slider = $("timeline") as HTMLInputElement;
  slider.max = String(timelineDeltas.length);
  if (scrubbedTo === null) slider.value = slider.max;
  state.timelineVersions = timelineDeltas.length + 1;
}

function showVersion(index: number | null) {
  scrubbedTo = index !== null && index >= timelineDeltas.length ? null : index;
  if (scrubbedTo === null) {
    mapDirty = true;
    $("timeline-label").textContent = "live";
    return;
  }
  // Rebuild the chosen version from the base and the deltas up to it.
  const points: PointMap = new Map();
  const cameras: CameraMap = new Map();
  applyPoints(timelineBase.points, points);
  applyCameras(timelineBase.cameras, cameras);
  for (let i = 0; i <= scrubbedTo && i < timelineDeltas.length; i++) applyDelta(timelineDeltas[i], points, cameras);
  const version = scrubbedTo < 0 ? num(timelineBase.version) : num(timelineDeltas[scrubbedTo].version);
  view.setPoints(points.values());
  view.setCameras([...cameras.values()].sort((a, b) => a.frame - b.frame).map((c) => c.pose), imageSize.width / imageSize.height);
  state.shownPoints = points.size;
  state.shownVersion = version;
  $("timeline-label").textContent = `map v${version}: ${points.size} points, ${cameras.size} keyframes`;
}

function onMapDelta(d: any) {
  timelineDeltas.push(d);
  updateTimeline();
  applyDelta(d, mapPoints, mapCameras);
  state.mapVersion = num(d.version);
  mapDirty = true;
}

function onSnapshot(s: any) {
  timelineBase = s;
  timelineDeltas.length = 0;
  scrubbedTo = null;
  updateTimeline();
  mapPoints.clear();
  mapCameras.clear();
  applyPoints(s.points);
  applyCameras(s.cameras);
  state.snapshots++;
  state.lastSnapshotPoints = mapPoints.size;
  state.mapVersion = num(s.version);
  mapDirty = true;
}

function onStats(s: any) {
  state.fps = s.framesPerSecond ?? 0;
  state.latencyP99 = s.poseLatencyP99Ms ?? 0;
  history.fps.push(state.fps);
}

function onEvent(e: any) {
  if (e.blockSolved) {
    if (e.blockSolved.accepted) state.blocksAccepted++;
    else state.blocksRefused++;
    state.lastEvent = `block ${num(e.blockSolved.firstFrameId)}–${num(e.blockSolved.lastFrameId)}: ` +
      (!e.blockSolved.accepted ? `refused (${e.blockSolved.message})`
        : e.blockSolved.extendedFromMap ? `extended from the map (${e.blockSolved.message})` : "pasted");
  } else if (e.warning) {
    state.lastEvent = `warning: ${e.warning}`;
  } else if (e.cameraLost) {
    state.lastEvent = `camera lost: ${e.cameraLost}`;
  } else if (e.sessionStarted) {
    state.lastEvent = `session started: ${e.sessionStarted}`;
    state.sessionId = e.sessionStarted;
    state.blocksAccepted = state.blocksRefused = 0;
  } else if (e.sessionStopped) {
    state.lastEvent = `session stopped: ${e.sessionStopped}`;
  }
}

// Features coloured by confidence (gamma, relative within the frame: red low, green high);
// re-found features drawn as squares, features lost in the last frames as crosses.
function drawTracks() {
  const canvas = $("tracks") as HTMLCanvasElement;
  if (canvas.width !== imageSize.width || canvas.height !== imageSize.height) {
    canvas.width = imageSize.width;
    canvas.height = imageSize.height;
  }
  // A CPU canvas: without a GPU, Chrome's accelerated canvas runs every stroke through software GL.
  const g = canvas.getContext("2d", { willReadFrequently: true })!;
  g.fillStyle = "#101418";
  g.fillRect(0, 0, canvas.width, canvas.height);
  if (previewImage) {
    // The camera image, scaled up from the preview's size and dimmed so the features stand out.
    g.globalAlpha = 0.75;
    g.drawImage(previewImage, 0, 0, canvas.width, canvas.height);
    g.globalAlpha = 1;
  }
  // Features coloured by confidence from red (low) to green (the frame's best), in ten shades, one
  // path per shade; circles for tracked features, squares for those found again.
  const shades = 10;
  let best = 1e-9;
  for (const p of tracks.values()) best = Math.max(best, p.confidence);
  const paths = Array.from({ length: shades }, () => new Path2D());
  for (const p of tracks.values()) {
    const c = Math.min(1, Math.max(0, p.confidence / best));
    const path = paths[Math.min(shades - 1, Math.floor(c * shades))];
    if (p.resumed) {
      path.rect(p.x - 3, p.y - 3, 6, 6);
    } else {
      path.moveTo(p.x + 3, p.y);
      path.arc(p.x, p.y, 3, 0, 2 * Math.PI);
    }
  }
  g.lineWidth = 1.5;
  paths.forEach((path, i) => {
    g.strokeStyle = `hsl(${Math.round((120 * (i + 0.5)) / shades)}, 90%, 55%)`;
    g.stroke(path);
  });
  g.strokeStyle = "#e53935";
  g.beginPath();
  for (const l of lostMarks) {
    g.moveTo(l.x - 3, l.y - 3); g.lineTo(l.x + 3, l.y + 3);
    g.moveTo(l.x + 3, l.y - 3); g.lineTo(l.x - 3, l.y + 3);
  }
  g.stroke();
}

const drawnPlots = new Map<string, string>();  // what each plot shows now: it is redrawn only when that changes
function sparkline(id: string, values: number[], label: string, unit: string) {
  const canvas = $(id) as HTMLCanvasElement;
  const v = values.slice(-120);
  const signature = `${values.length} ${v.length ? v[v.length - 1] : ""}`;
  if (drawnPlots.get(id) === signature) return;
  drawnPlots.set(id, signature);
  const g = canvas.getContext("2d", { willReadFrequently: true })!;
  g.clearRect(0, 0, canvas.width, canvas.height);
  g.fillStyle = "#9aa5b1";
  g.font = "11px sans-serif";
  const last = v.length ? v[v.length - 1] : 0;
  g.fillText(`${label} ${last.toFixed(unit === "ms" ? 1 : 0)} ${unit}`, 4, 12);
  if (v.length < 2) return;
  const hi = Math.max(...v, 1e-9);
  g.strokeStyle = "#4fc3f7";
  g.beginPath();
  v.forEach((x, i) => {
    const px = (i / (v.length - 1)) * canvas.width;
    const py = canvas.height - 2 - (x / hi) * (canvas.height - 18);
    if (i === 0) g.moveTo(px, py); else g.lineTo(px, py);
  });
  g.stroke();
}

// ---- keyframed camera paths (KKH section 7): keyframes are views set by orbiting or through the
// lens; the daemon builds the frames between them; the page plays and exports them. ----
const keyframes: { frame: number; camFromWorld: any; fx: number }[] = [];
let lastPath: any = null;
let pathIntrinsics: any = null;

function addKeyframe() {
  const v = view.virtualCamera();
  pathIntrinsics = v.intrinsics;
  keyframes.push({ frame: keyframes.length === 0 ? 0 : keyframes[keyframes.length - 1].frame + 60,
    camFromWorld: { rotation: v.rotation, translation: v.translation }, fx: v.intrinsics.fx });
  state.pathKeyframes = keyframes.length;
  setStatus(`${keyframes.length} keyframe(s), 2 s apart; the picked points are the path's control points`);
}

function pathMessage() {
  return {
    intrinsics: pathIntrinsics, keyframes,
    controlPoints: view.pickedPoints, framesPerSecond: 30,
  };
}

function playPath() {
  if (keyframes.length < 2) {
    setStatus("a path needs two keyframes or more");
    return;
  }
  control({ buildCameraPath: { path: pathMessage() } });
}

function onCameraPath(path: any) {
  lastPath = path;
  state.pathFrames = (path.frames ?? []).length;
  state.pathTraceErrorPx = path.maxTraceErrorPx ?? 0;
  setStatus(`path of ${state.pathFrames} frames; control points within ${state.pathTraceErrorPx.toFixed(2)} px of their lines`);
  let i = 0;
  state.pathPlayedFrames = 0;
  const fps = path.framesPerSecond || 30;
  const timer = setInterval(() => {
    const f = path.frames[i];
    if (!f) {
      clearInterval(timer);
      return;
    }
    view.applySolvedView(f.camFromWorld ?? {}, (f.fx ?? 0) * (pathIntrinsics.fy / pathIntrinsics.fx));
    state.pathPlayedFrames = ++i;
  }, 1000 / fps);
}

function download(name: string, text: string, type: string) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(new Blob([text], { type }));
  a.download = name;
  a.click();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}

// path.json: the CameraPath message in protobuf's JSON mapping (what `parasight render-path` reads);
// path.tum: its frames as camera-to-world TUM lines.
function exportPath() {
  const path = lastPath ?? pathMessage();
  download("path.json", JSON.stringify(path, (k, v) => (v && typeof v === "object" && "low" in v && "high" in v ? Number(v) : v), 2), "application/json");
  if (lastPath) {
    const fps = lastPath.framesPerSecond || 30;
    const lines = ["# parasight viewer camera path: time tx ty tz qx qy qz qw (camera-to-world)"];
    lastPath.frames.forEach((f: any, i: number) => {
      const { centre, orientation } = cameraInWorld(f.camFromWorld ?? {});
      lines.push(`${(i / fps).toFixed(6)} ${centre.x} ${centre.y} ${centre.z} ${orientation.x} ${orientation.y} ${orientation.z} ${orientation.w}`);
    });
    download("path.tum", lines.join("\n") + "\n", "text/plain");
  }
}

function setStatus(text: string) { $("status").textContent = text; }

function setText(id: string, text: string) {
  const element = $(id);
  if (element.textContent !== text) element.textContent = text;
}

function refresh() {
  if (latestPose) {
    const tracking = state.poseStatus === "POSE_TRACKING";
    view.setLiveCamera(latestPose.camFromWorld && state.poseStatus !== "POSE_INITIALISING" ? latestPose.camFromWorld : null, tracking);
    latestPose = null;
  }
  if (mapDirty && scrubbedTo === null) {
    mapDirty = false;
    view.setPoints([...mapPoints.values()].filter((p) => p.segment === liveSegment));
    const cameras = [...mapCameras.values()].filter((c) => c.segment === liveSegment).sort((a, b) => a.frame - b.frame).map((c) => c.pose);
    view.setCameras(cameras, imageSize.width / imageSize.height);
  }
  state.points = mapPoints.size;
  state.cameras = mapCameras.size;
  for (const h of Object.values(history)) if (h.length > 600) h.splice(0, h.length - 600);
  // The status bar and the plots change a few times a second at most; without a GPU each change
  // of the page costs a software re-raster and composite, so unchanged text is not written again.
  if (++ticks % Math.round(viewerFps / statusFps) === 0) {
    setText("stat-session", state.welcome ? `${state.sessionId} · ${state.welcome.sourceUri}` : "—");
    setText("stat-fps", state.fps.toFixed(1));
    setText("stat-features", String(state.features));
    setText("stat-pose", state.poseStatus.replace("POSE_", "").toLowerCase() || "—");
    setText("stat-latency", state.latencyP99.toFixed(1));
    setText("stat-blocks", `${state.blocksAccepted} / ${state.blocksRefused}`);
    setText("stat-points", String(state.points));
    setText("stat-cameras", String(state.cameras));
    setText("stat-event", state.lastEvent);
    sparkline("plot-fps", history.fps, "fps", "");
    sparkline("plot-features", history.features, "features", "");
    sparkline("plot-latency", history.latency, "latency", "ms");
  }
  if (tracksChanged) {
    tracksChanged = false;
    drawTracks();
  }
  view.flush();
}

async function main() {
  try {
    protocol = await Protocol.load();
  } catch (e) {
    setStatus(String(e));
    return;
  }
  $("reset").onclick = () => {
    // The daemon sends a snapshot of the new (empty) map; clear at once so the click shows.
    mapPoints.clear();
    mapCameras.clear();
    mapDirty = true;
    view.clear();
    control({ reset: {} });
  };
  $("stop").onclick = () => control({ stopSession: {} });
  $("start").onclick = () => {
    const uri = ($("sources") as HTMLSelectElement).value;
    control({ startSession: { sourceUri: uri } });
  };
  $("list").onclick = () => control({ listSources: {} });
  view.onSolveView = (request) => {
    const id = requestId++;
    lensRequests.set(id, performance.now());
    send({ controlRequest: { requestId: id, solveView: request } } as Envelope);
  };
  ($("lens") as HTMLInputElement).onchange = (e) => {
    const on = (e.target as HTMLInputElement).checked;
    view.setThroughTheLens(on);
    setStatus(on ? "through the lens: click map points to pick them, drag one to move the camera (the others stay put)" : "orbit: drag to turn, right-drag to pan, wheel to zoom");
  };
  $("clear-picks").onclick = () => view.clearPicks();
  ($("timeline") as HTMLInputElement).oninput = (e) => {
    // 0: the snapshot the history starts from; k: after its k-th delta; the right end: live.
    const value = Number((e.target as HTMLInputElement).value);
    showVersion(value >= timelineDeltas.length ? null : value - 1);
  };
  $("add-keyframe").onclick = addKeyframe;
  $("clear-path").onclick = () => { keyframes.length = 0; lastPath = null; state.pathKeyframes = 0; setStatus("path cleared"); };
  $("play-path").onclick = playPath;
  $("export-path").onclick = exportPath;
  ($("follow") as HTMLInputElement).onchange = (e) => { view.follow = (e.target as HTMLInputElement).checked; };
  setInterval(refresh, 1000 / viewerFps);
  connect();
}

main();
