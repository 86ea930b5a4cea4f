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
  private dirty = true;  // render on demand: software GL (no GPU) must not redraw 60 times a second
  follow = false;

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
    this.scene.add(new THREE.AxesHelper(0.1));
    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();
    this.controls.addEventListener("change", () => { this.dirty = true; });
    const loop = () => {
      this.controls.update();
      if (this.dirty) {
        this.dirty = false;
        this.renderer.render(this.scene, this.camera);
      }
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  }

  private resize() {
    const w = Math.max(1, this.container.clientWidth), h = Math.max(1, this.container.clientHeight);
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.dirty = true;
  }

  setPoints(points: Iterable<{ x: number; y: number; z: number; colour: number }>) {
    const p: number[] = [], c: number[] = [];
    const box = new THREE.Box3();
    for (const q of points) {
      p.push(q.x, q.y, q.z);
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
    this.dirty = true;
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
    this.dirty = true;
  }

  setLiveCamera(pose: PoseLike | null, tracking: boolean) {
    if (!pose) {
      if (this.live.visible) this.dirty = true;
      this.live.visible = false;
      return;
    }
    const { centre, orientation } = cameraInWorld(pose);
    this.live.position.copy(centre);
    this.live.quaternion.copy(orientation);
    this.live.scale.setScalar(this.frustumSize * 1.5);
    (this.live.material as THREE.LineBasicMaterial).color.set(tracking ? 0xffb300 : 0xe53935);
    this.live.visible = true;
    this.dirty = true;
    if (this.follow) {
      const world = centre.clone().applyEuler(this.root.rotation);
      const offset = this.camera.position.clone().sub(this.controls.target);
      this.controls.target.copy(world);
      this.camera.position.copy(world.clone().add(offset));
    }
  }

  clear() {
    this.setPoints([]);
    this.setCameras([], 4 / 3);
    this.live.visible = false;
    this.framed = false;
  }
}
