// The 3D view: map points, keyframe frustums, the trajectory through them and the live camera.
// Poses arrive as cam_from_world in the computer-vision frame (x right, y down, z forward); the
// scene shows them under one root turned 180 degrees about x, so that "up" is up on screen.
import * as THREE from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

export interface PoseLike {
  rotation?: { w?: number; x?: number; y?: number; z?: number };
  translation?: { x?: number; y?: number; z?: number };
}

// world_from_cam of a cam_from_world pose: the camera's centre and orientation in the world.
export function cameraInWorld(pose: PoseLike): { centre: THREE.Vector3; orientation: THREE.Quaternion } {
  const r = pose.rotation ?? {};
  const q = new THREE.Quaternion(r.x ?? 0, r.y ?? 0, r.z ?? 0, r.w ?? 1).normalize();
  const t = new THREE.Vector3(pose.translation?.x ?? 0, pose.translation?.y ?? 0, pose.translation?.z ?? 0);
  const inverse = q.clone().invert();
  const centre = t.applyQuaternion(inverse).multiplyScalar(-1);
  return { centre, orientation: inverse };
}

function frustumGeometry(size: number, aspect: number): THREE.BufferGeometry {
  const w = size * 0.5 * aspect, h = size * 0.5, d = size;
  const c = [0, 0, 0];
  const corners = [[-w, -h, d], [w, -h, d], [w, h, d], [-w, h, d]];
  const v: number[] = [];
  for (const k of corners) v.push(...c, ...k);
  for (let i = 0; i < 4; i++) v.push(...corners[i], ...corners[(i + 1) % 4]);
  // a tick on the image's top edge (y is down in camera coordinates)
  v.push(0, -h, d, 0, -h * 1.4, d);
  const g = new THREE.BufferGeometry();
  g.setAttribute("position", new THREE.Float32BufferAttribute(v, 3));
  return g;
}

// Through-the-lens camera control (Kyung, Kim & Hong 1996) in the 3D view: map points are picked
// by clicking near them; dragging one moves the virtual camera so that it follows the mouse while
// the other picked points stay where they are on screen. The daemon solves each step (solve_view).
export interface ViewGoalMessage { point: { x: number; y: number; z: number }; x: number; y: number }
export interface SolveViewMessage {
  start: { rotation: { w: number; x: number; y: number; z: number }; translation: { x: number; y: number; z: number } };
  intrinsics: { width: number; height: number; fx: number; fy: number; cx: number; cy: number };
  goals: ViewGoalMessage[];
}

// The computer-vision camera frame from three.js's (x right, y up, looking down -z): flip y and z.
const FLIP = new THREE.Matrix4().makeScale(1, -1, -1);

export class MapView {
  readonly renderer: THREE.WebGLRenderer;
  private scene = new THREE.Scene();
  private camera: THREE.PerspectiveCamera;
  private controls: OrbitControls;
  private root = new THREE.Group();
  private points: THREE.Points;
  private keyframes: THREE.LineSegments;
  private trajectory: THREE.Line;
  private live: THREE.LineSegments;
  private frustumSize = 0.05;
  private framed = false;
  // Render on demand: software GL (no GPU) must not redraw 60 times a second. What the user does
  // (orbiting, dragging through the lens, resizing) is drawn at the display's rate; what the daemon
  // sends (map, keyframes, the live camera) only when the page's frame clock calls flush(), in the
  // same task as the image view and the status bar, so that the browser composites once per tick.
  private dirty = true;
  private frameRequested = false;
  follow = false;
  // Through-the-lens mode: picked map points (CV world coordinates) and the one being dragged.
  private lens = false;
  private picked: { x: number; y: number; z: number }[] = [];
  private pickedMarks: THREE.Points;
  private dragging = -1;
  private pinned: { x: number; y: number }[] = [];
  private mouse = { x: 0, y: 0 };
  private awaiting = false;      // a solve_view is in flight: send the next when it is answered
  private mouseMoved = false;
  private cloud: { x: number; y: number; z: number }[] = [];
  onSolveView: ((request: SolveViewMessage) => void) | null = null;

  constructor(private container: HTMLElement) {
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio);
    this.renderer.setClearColor(0x101418);
    container.appendChild(this.renderer.domElement);
    this.camera = new THREE.PerspectiveCamera(55, 1, 0.001, 1000);
    this.camera.position.set(0, 0.5, 2);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.root.rotation.x = Math.PI;
    this.scene.add(this.root);
    this.points = new THREE.Points(new THREE.BufferGeometry(),
      new THREE.PointsMaterial({ size: 3, sizeAttenuation: false, vertexColors: true }));
    // Every keyframe's frustum in one geometry: one draw call however long the session.
    this.keyframes = new THREE.LineSegments(new THREE.BufferGeometry(), new THREE.LineBasicMaterial({ color: 0x81c784 }));
    this.root.add(this.points, this.keyframes);
    this.trajectory = new THREE.Line(new THREE.BufferGeometry(), new THREE.LineBasicMaterial({ color: 0x4fc3f7 }));
    this.root.add(this.trajectory);
    this.live = new THREE.LineSegments(frustumGeometry(1, 4 / 3), new THREE.LineBasicMaterial({ color: 0xffb300 }));
    this.live.visible = false;
    this.root.add(this.live);
    this.pickedMarks = new THREE.Points(new THREE.BufferGeometry(),
      new THREE.PointsMaterial({ size: 9, sizeAttenuation: false, color: 0xff5252 }));
    this.root.add(this.pickedMarks);
    const canvas = this.renderer.domElement;
    canvas.addEventListener("pointerdown", (e) => this.onPointerDown(e));
    canvas.addEventListener("pointermove", (e) => this.onPointerMove(e));
    window.addEventListener("pointerup", () => { this.dragging = -1; });
    this.scene.add(new THREE.AxesHelper(0.1));
    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();
    this.controls.addEventListener("change", () => { this.invalidate(true); });
  }

  // Draws the scene if anything changed since it was last drawn.
  flush() {
    // (OrbitControls.update re-aims the camera at its target with its up vector: not while the
    // camera is being moved through the lens, which may also roll it.)
    if (!this.lens) this.controls.update();
    if (!this.dirty) return;
    this.dirty = false;
    this.renderer.render(this.scene, this.camera);
  }

  // No animation loop runs while nothing changes: an idle page costs the machine nothing.
  private invalidate(urgent: boolean) {
    this.dirty = true;
    if (urgent && !this.frameRequested) {
      this.frameRequested = true;
      requestAnimationFrame(() => { this.frameRequested = false; this.flush(); });
    }
  }

  private resize() {
    const w = Math.max(1, this.container.clientWidth), h = Math.max(1, this.container.clientHeight);
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.invalidate(true);
  }

  setPoints(points: Iterable<{ x: number; y: number; z: number; colour: number }>) {
    const p: number[] = [], c: number[] = [];
    this.cloud = [];
    const box = new THREE.Box3();
    for (const q of points) {
      p.push(q.x, q.y, q.z);
      this.cloud.push({ x: q.x, y: q.y, z: q.z });
      const rgb = q.colour || 0xd0d0d0;
      c.push(((rgb >> 16) & 255) / 255, ((rgb >> 8) & 255) / 255, (rgb & 255) / 255);
      box.expandByPoint(new THREE.Vector3(q.x, q.y, q.z));
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.Float32BufferAttribute(p, 3));
    g.setAttribute("color", new THREE.Float32BufferAttribute(c, 3));
    this.points.geometry.dispose();
    this.points.geometry = g;
    if (p.length > 0 && !this.framed) {
      // Frame the first map once: the scene's size sets the frustums' size and the view distance.
      const size = box.getSize(new THREE.Vector3()).length();
      this.frustumSize = Math.max(1e-3, size * 0.015);
      const centre = box.getCenter(new THREE.Vector3()).applyEuler(this.root.rotation);
      this.controls.target.copy(centre);
      this.camera.position.copy(centre.clone().add(new THREE.Vector3(0, size * 0.4, size * 1.2)));
      this.framed = true;
    }
    this.invalidate(false);
  }

  setCameras(cameras: PoseLike[], aspect: number) {
    const unit = frustumGeometry(this.frustumSize, aspect).getAttribute("position");
    const lines = new Float32Array(unit.count * 3 * cameras.length);
    const centres: number[] = [];
    const v = new THREE.Vector3();
    cameras.forEach((pose, i) => {
      const { centre, orientation } = cameraInWorld(pose);
      for (let k = 0; k < unit.count; k++) {
        v.fromBufferAttribute(unit, k).applyQuaternion(orientation).add(centre);
        lines.set([v.x, v.y, v.z], (i * unit.count + k) * 3);
      }
      centres.push(centre.x, centre.y, centre.z);
    });
    const f = new THREE.BufferGeometry();
    f.setAttribute("position", new THREE.BufferAttribute(lines, 3));
    this.keyframes.geometry.dispose();
    this.keyframes.geometry = f;
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.Float32BufferAttribute(centres, 3));
    this.trajectory.geometry.dispose();
    this.trajectory.geometry = g;
    this.invalidate(false);
  }

  setLiveCamera(pose: PoseLike | null, tracking: boolean) {
    if (!pose) {
      if (this.live.visible) this.invalidate(false);
      this.live.visible = false;
      return;
    }
    const { centre, orientation } = cameraInWorld(pose);
    this.live.position.copy(centre);
    this.live.quaternion.copy(orientation);
    this.live.scale.setScalar(this.frustumSize * 1.5);
    (this.live.material as THREE.LineBasicMaterial).color.set(tracking ? 0xffb300 : 0xe53935);
    this.live.visible = true;
    this.invalidate(false);
    if (this.follow) {
      const world = centre.clone().applyEuler(this.root.rotation);
      const offset = this.camera.position.clone().sub(this.controls.target);
      this.controls.target.copy(world);
      this.camera.position.copy(world.clone().add(offset));
    }
  }

  // ---- through-the-lens control ----

  setThroughTheLens(on: boolean) {
    this.lens = on;
    this.controls.enabled = !on;
    if (!on) {
      this.clearPicks();
      // Orbiting resumes about the point ahead, with the camera's own up as up.
      this.camera.up.copy(new THREE.Vector3(0, 1, 0).applyQuaternion(this.camera.quaternion));
    }
  }

  clearPicks() {
    this.picked = [];
    this.dragging = -1;
    this.updatePickedMarks();
  }

  get pickedCount() { return this.picked.length; }
  get pickedPoints() { return [...this.picked]; }

  // Where a CV-world point appears in the view, in CSS pixels of the canvas (null: behind).
  project(p: { x: number; y: number; z: number }): { x: number; y: number } | null {
    const v = new THREE.Vector3(p.x, p.y, p.z).applyMatrix4(this.root.matrixWorld);
    const inCamera = v.clone().applyMatrix4(this.camera.matrixWorldInverse);
    if (inCamera.z >= 0) return null;
    v.project(this.camera);
    const w = this.renderer.domElement.clientWidth, h = this.renderer.domElement.clientHeight;
    return { x: (v.x + 1) / 2 * w, y: (1 - v.y) / 2 * h };
  }

  // The virtual camera as the protocol describes cameras: cam_from_world in the CV frame, pinhole.
  virtualCamera(): SolveViewMessage["start"] & { intrinsics: SolveViewMessage["intrinsics"] } {
    this.root.updateMatrixWorld();
    this.camera.updateMatrixWorld();
    const m = FLIP.clone().multiply(this.camera.matrixWorldInverse).multiply(this.root.matrixWorld);
    const q = new THREE.Quaternion().setFromRotationMatrix(m);
    const t = new THREE.Vector3().setFromMatrixPosition(m);
    const w = this.renderer.domElement.clientWidth, h = this.renderer.domElement.clientHeight;
    const f = (h / 2) / Math.tan(THREE.MathUtils.degToRad(this.camera.fov) / 2);
    return {
      rotation: { w: q.w, x: q.x, y: q.y, z: q.z },
      translation: { x: t.x, y: t.y, z: t.z },
      intrinsics: { width: w, height: h, fx: f, fy: f, cx: w / 2, cy: h / 2 },
    };
  }

  // Applies a solved cam_from_world (CV frame) and focal length to the virtual camera.
  applySolvedView(pose: PoseLike, fy: number) {
    const r = pose.rotation ?? {};
    const m = new THREE.Matrix4().compose(
      new THREE.Vector3(pose.translation?.x ?? 0, pose.translation?.y ?? 0, pose.translation?.z ?? 0),
      new THREE.Quaternion(r.x ?? 0, r.y ?? 0, r.z ?? 0, r.w ?? 1).normalize(), new THREE.Vector3(1, 1, 1));
    // view = FLIP^-1 * cam_from_world * root^-1 (FLIP is its own inverse).
    const view = FLIP.clone().multiply(m).multiply(this.root.matrixWorld.clone().invert());
    const world = view.invert();
    const distance = this.camera.position.distanceTo(this.controls.target);
    world.decompose(this.camera.position, this.camera.quaternion, new THREE.Vector3());
    const h = this.renderer.domElement.clientHeight;
    if (fy > 0) this.camera.fov = THREE.MathUtils.clamp(THREE.MathUtils.radToDeg(2 * Math.atan((h / 2) / fy)), 5, 150);
    this.camera.updateProjectionMatrix();
    this.camera.updateMatrixWorld();
    // The orbit target stays in front of the camera at the distance it had.
    const forward = new THREE.Vector3(0, 0, -1).applyQuaternion(this.camera.quaternion);
    this.controls.target.copy(this.camera.position.clone().add(forward.multiplyScalar(distance)));
    this.invalidate(true);
  }

  // Called when the daemon answered the last solve_view: the next one may go.
  solveAnswered() {
    this.awaiting = false;
    if (this.mouseMoved && this.dragging >= 0) this.requestSolve();
  }

  private updatePickedMarks() {
    const p: number[] = [];
    for (const q of this.picked) p.push(q.x, q.y, q.z);
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.Float32BufferAttribute(p, 3));
    this.pickedMarks.geometry.dispose();
    this.pickedMarks.geometry = g;
    this.invalidate(true);
  }

  private localMouse(e: PointerEvent) {
    const rect = this.renderer.domElement.getBoundingClientRect();
    return { x: e.clientX - rect.left, y: e.clientY - rect.top };
  }

  private onPointerDown(e: PointerEvent) {
    if (!this.lens) return;
    const at = this.localMouse(e);
    // A picked point near the pointer starts a drag; otherwise the nearest map point is picked.
    let best = -1, bestDistance = 12;
    this.picked.forEach((p, i) => {
      const s = this.project(p);
      if (s && Math.hypot(s.x - at.x, s.y - at.y) < bestDistance) { best = i; bestDistance = Math.hypot(s.x - at.x, s.y - at.y); }
    });
    if (best < 0) {
      let nearest = -1; bestDistance = 10;
      this.cloud.forEach((p, i) => {
        const s = this.project(p);
        if (s && Math.hypot(s.x - at.x, s.y - at.y) < bestDistance) { nearest = i; bestDistance = Math.hypot(s.x - at.x, s.y - at.y); }
      });
      if (nearest < 0) return;
      if (this.picked.length >= 8) this.picked.shift();
      this.picked.push(this.cloud[nearest]);
      this.updatePickedMarks();
      best = this.picked.length - 1;
    }
    this.dragging = best;
    this.pinned = this.picked.map((p) => this.project(p) ?? { x: 0, y: 0 });
    this.mouse = at;
  }

  private onPointerMove(e: PointerEvent) {
    if (!this.lens || this.dragging < 0) return;
    this.mouse = this.localMouse(e);
    this.mouseMoved = true;
    if (!this.awaiting) this.requestSolve();
  }

  private requestSolve() {
    if (!this.onSolveView) return;
    const camera = this.virtualCamera();
    const goals = this.picked.map((p, i) => {
      const at = i === this.dragging ? this.mouse : this.pinned[i];
      return { point: p, x: at.x, y: at.y };
    });
    this.awaiting = true;
    this.mouseMoved = false;
    this.onSolveView({ start: { rotation: camera.rotation, translation: camera.translation }, intrinsics: camera.intrinsics, goals });
  }

  clear() {
    this.setPoints([]);
    this.setCameras([], 4 / 3);
    this.live.visible = false;
    this.framed = false;
  }
}
