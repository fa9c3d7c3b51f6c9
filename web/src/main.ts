// The lightslab browser viewer: loads a light field through the viewer API, keeps its
// compressed form in GPU memory and renders it in the fragment shader.
//
// window.lightslab (for tests and scripts):
//   ready   Promise<void>, resolved once the first complete frame is drawn with all data
//           uploaded. It is also RESOLVED (never rejected) when loading fails, with `error`
//           set: callers `await ready` and then check `error` (no unhandled rejections).
//   error   the message shown in #error, or null
//   frame() draw now, synchronously;  pixels() the canvas RGBA, top row first
//   info    layout, texture split and bytes, limits, whether anything was decoded on load,
//           `depth`: "none" (no depth channel), "available", "loading" or "loaded"
//   fps     frames per second of the last second of drawing
//
// Query parameters: ?embed=1 (only the canvas, at the view's resolution), ?api=URL (another
// API base, default api/), ?max_texture=N and ?max_layers=N (lower the WebGL limits the
// page plans with, to force a texture split), ?continuous=1 (draw every animation frame
// rather than on change, for frame-rate readings).

import { Api } from "./api";
import { attachControls } from "./controls";
import { axisDirections, centroid, defaultOrbit, orbitCamera, type Orbit, type V3 } from "./geometry";
import { buildPlan, loadData, loadDepth, setCaptured, textureInfo, uploadViews, type Plan } from "./plan";
import { Renderer, type DrawState } from "./renderer";
import type { Limits } from "./stores";
import { hasDepth, type Camera, type Manifest } from "./types";
import { Panel, setFps, setStatus, showError } from "./ui";
import { formatFragment, parseFragment, parseOptions, type Fragment, type Options, type Settings } from "./view";

interface LightslabApi {
  ready: Promise<void>;
  error: string | null;
  frame: () => void;
  pixels: () => Uint8Array;
  info: Record<string, unknown>;
  fps: number;
}

declare global {
  interface Window {
    lightslab: LightslabApi;
  }
}

let resolveReady: () => void = () => undefined;
const api: LightslabApi = {
  ready: new Promise<void>((r) => (resolveReady = r)),
  error: null,
  frame: () => undefined,
  pixels: () => new Uint8Array(0),
  info: {},
  fps: 0,
};
window.lightslab = api;

function fail(e: unknown): void {
  const msg = e instanceof Error ? e.message : String(e);
  api.error = msg;
  showError(msg);
  setStatus("error");
  resolveReady();
}

class Viewer {
  private frag: Fragment;
  private orbit: Orbit | null = null;
  private dirty = true;
  private frameTimes: number[] = [];
  private lastMs = 0;
  private hashTimer = 0;
  private readonly stage = document.getElementById("stage")!;
  private panel: Panel | null = null;
  private depthLoad: Promise<void> | null = null;

  constructor(
    private readonly canvas: HTMLCanvasElement,
    private readonly opts: Options,
    private readonly plan: Plan,
    private readonly renderer: Renderer,
    private readonly client: Api,
    frag: Fragment,
  ) {
    this.frag = frag;
    this.checkView();
    if (frag.view.kind === "orbit") this.orbit = frag.view.orbit;
  }

  private get m(): Manifest {
    return this.plan.m;
  }

  private checkView(): void {
    checkMode(this.frag, this.m);
    const v = this.frag.view;
    if (v.kind !== "uv") return;
    const s = this.m.slabs[v.slab];
    if (!s) throw new Error(`URL fragment slab=${v.slab}: the light field has ${this.m.slabs.length} slab(s)`);
    const [nv, nu] = s.shape;
    if (!(v.row >= -0.5 && v.row <= nv - 0.5 && v.col >= -0.5 && v.col <= nu - 0.5)) {
      throw new Error(`URL fragment uv=${v.row},${v.col}: outside slab ${v.slab}'s grid (rows 0..${nv - 1}, cols 0..${nu - 1})`);
    }
  }

  /** Canvas size in pixels: the view's own resolution for uv= and cam= views. */
  private size(): [number, number] {
    const v = this.frag.view;
    if (v.kind === "uv") {
      const s = this.m.slabs[v.slab]!;
      return [s.shape[3], s.shape[2]];
    }
    if (v.kind === "cam") return [v.cam.width, v.cam.height];
    if (this.opts.embed) return [Math.max(1, window.innerWidth), Math.max(1, window.innerHeight)];
    const dpr = Math.min(2, window.devicePixelRatio || 1);
    return [Math.max(1, Math.round(this.stage.clientWidth * dpr)), Math.max(1, Math.round(this.stage.clientHeight * dpr))];
  }

  private layout(): [number, number] {
    const [w, h] = this.size();
    const c = this.canvas;
    if (c.width !== w || c.height !== h) {
      c.width = w;
      c.height = h;
    }
    const fill = this.frag.view.kind === "orbit" && !this.opts.embed;
    this.stage.classList.toggle("fill", fill);
    if (this.opts.embed) {
      // canvas pixels == view pixels (device pixel ratio ignored)
      c.style.width = `${w}px`;
      c.style.height = `${h}px`;
    }
    return [w, h];
  }

  private partial(): boolean {
    return this.m.slabs.some((s) => s.captured?.includes("0"));
  }

  private drawState(w: number, h: number): DrawState {
    const v = this.frag.view;
    const s = this.frag.settings;
    let view: DrawState["view"];
    if (v.kind === "uv") view = { kind: "grid", slab: v.slab, fu: v.col, fv: v.row };
    else if (v.kind === "cam") view = { kind: "camera", cam: v.cam };
    else {
      if (!this.orbit) this.orbit = defaultOrbit(this.m.slabs, w / h);
      const cam = orbitCamera(this.orbit, w, h);
      if (!cam) throw new Error("the interactive camera is degenerate (up parallel to the view direction)");
      view = { kind: "camera", cam };
    }
    return { ...s, partial: this.partial(), view };
  }

  /** Mode depth's data, fetched the first time the mode is shown; until it is in, frames
   * are not drawn (the last one stays), then the view is drawn. */
  private depthReady(): boolean {
    if (this.plan.depthLoaded) return true;
    if (!this.depthLoad) {
      setDepthState("loading");
      setStatus("loading the depth…");
      this.depthLoad = loadDepth(this.client, this.plan, (b) => setStatus(`loading the depth: ${(b / 2 ** 20).toFixed(1)} MiB`)).then(
        () => {
          setDepthState("loaded");
          this.updateStatus();
          this.dirty = true;
        },
        (e: unknown) => fail(e),
      );
    }
    return false;
  }

  frame(): void {
    if (this.frag.settings.mode === "depth" && !this.depthReady()) return;
    const t0 = performance.now();
    const [w, h] = this.layout();
    this.renderer.draw(this.drawState(w, h));
    this.lastMs = performance.now() - t0;
    this.dirty = false;
    const now = performance.now();
    this.frameTimes.push(now);
    while (this.frameTimes.length && this.frameTimes[0]! < now - 1000) this.frameTimes.shift();
    const n = this.frameTimes.length;
    // frames are drawn on demand (or every animation frame with ?continuous=1): the rate
    // over the last second of drawing; a lone frame keeps the last rate
    if (n > 1) api.fps = ((n - 1) * 1000) / Math.max(1, now - this.frameTimes[0]!);
    setFps(api.fps, this.lastMs);
  }

  /** The interactive camera, converting a fixed uv= or cam= view on the first gesture. */
  private interactive(): Orbit {
    const v = this.frag.view;
    if (v.kind === "orbit" && this.orbit) return this.orbit;
    const [w, h] = this.size();
    let o: Orbit = this.orbit ?? defaultOrbit(this.m.slabs, w / h);
    if (v.kind === "cam") o = orbitOfCamera(v.cam, this.m);
    else if (v.kind === "uv") o = orbitOfUv(this.m, v.slab, v.row, v.col, o.fov);
    this.frag = { ...this.frag, view: { kind: "orbit", orbit: o } };
    this.orbit = o;
    return o;
  }

  private setOrbit(o: Orbit): void {
    this.orbit = o;
    this.frag = { ...this.frag, view: { kind: "orbit", orbit: o } };
    this.changed();
  }

  private changed(): void {
    this.dirty = true;
    this.panel?.show(this.frag.settings);
    // replaceState at most a few times a second: browsers throttle (and warn) beyond that
    if (!this.hashTimer) {
      this.hashTimer = window.setTimeout(() => {
        this.hashTimer = 0;
        const f = this.frag.view.kind === "orbit" && this.orbit ? { ...this.frag, view: { kind: "orbit" as const, orbit: this.orbit } } : this.frag;
        history.replaceState(null, "", formatFragment(f));
      }, 200);
    }
  }

  start(): void {
    if (this.frag.view.kind === "orbit") this.changed(); // the default camera goes into the URL
    if (!this.opts.embed) {
      const maxAp = Math.max(...this.m.slabs.map((s) => Math.max(s.shape[0], s.shape[1])));
      this.panel = new Panel(
        maxAp,
        hasDepth(this.m),
        (s: Partial<Settings>) => {
          this.frag = { ...this.frag, settings: { ...this.frag.settings, ...s } };
          this.changed();
        },
        () => {
          this.frag = { ...this.frag, view: { kind: "orbit", orbit: null } };
          this.orbit = null;
          this.changed();
        },
      );
      this.panel.show(this.frag.settings);
      attachControls(this.canvas, () => this.interactive(), (o) => this.setOrbit(o));
    }
    window.addEventListener("resize", () => (this.dirty = true));
    window.addEventListener("hashchange", () => {
      try {
        this.frag = parseFragment(window.location.hash);
        this.checkView();
        this.orbit = this.frag.view.kind === "orbit" ? this.frag.view.orbit : null;
        this.panel?.show(this.frag.settings);
        this.dirty = true;
      } catch (e) {
        fail(e);
      }
    });
    const loop = (): void => {
      if (this.dirty || this.opts.continuous) {
        try {
          this.frame();
        } catch (e) {
          fail(e);
          return;
        }
      }
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
    this.updateStatus();
    if (this.m.live) window.setTimeout(() => void this.poll(), 1000);
  }

  private updateStatus(): void {
    const m = this.m;
    const total = m.slabs.reduce((s, x) => s + x.shape[0] * x.shape[1], 0);
    const inn = m.slabs.reduce((s, x) => s + [...(x.captured ?? "")].filter((c) => c !== "0").length, 0);
    const views = m.live || inn < total ? `${inn} of ${total} views in` : `${total} views`;
    const bytes = (textureInfo(this.plan).texture_bytes as number) / 2 ** 20;
    const depth = hasDepth(m) ? ` · depth${this.plan.depthLoaded ? "" : " (loaded when shown)"}` : "";
    setStatus(`${m.name} · ${m.layout} · ${m.slabs.length} slab(s) · ${views}${depth} · ${bytes.toFixed(1)} MiB textures`);
    api.info = { ...api.info, ...textureInfo(this.plan), views_in: inn, views_total: total, live: m.live, revision: m.revision };
  }

  /** While a scan runs: fetch the manifest about once a second and only the new views. */
  private async poll(): Promise<void> {
    try {
      const m = await this.client.manifest();
      const old = this.m;
      const same = m.name === old.name && m.slabs.length === old.slabs.length && m.slabs.every((s, k) => s.shape.join() === old.slabs[k]!.shape.join());
      if (!same) {
        window.location.reload(); // another light field: start over
        return;
      }
      if (m.revision !== old.revision && m.kind === "raw") {
        for (let k = 0; k < m.slabs.length; k++) {
          const was = old.slabs[k]!.captured ?? "";
          const now = m.slabs[k]!.captured ?? "";
          const ids: number[] = [];
          for (let i = 0; i < now.length; i++) if (now[i] !== "0" && was[i] === "0") ids.push(i);
          if (!ids.length) continue;
          const [, , nt, ns] = m.slabs[k]!.shape;
          for (let i = 0; i < ids.length; i += 64) {
            const part = ids.slice(i, i + 64);
            const b = await this.client.bytes(`raw/${k}.bin?views=${part.join(",")}`, part.length * nt * ns * 3);
            uploadViews(this.plan, k, part, new Uint8Array(b));
          }
          setCaptured(this.plan, k, now);
        }
      }
      // same geometry: the renderer keeps the plan object, only the manifest is new
      this.plan.m = m;
      this.dirty = true;
      this.updateStatus();
      if (m.live || this.partial()) window.setTimeout(() => void this.poll(), 1000);
    } catch (e) {
      setStatus(`polling: ${e instanceof Error ? e.message : String(e)}`);
      window.setTimeout(() => void this.poll(), 2000);
    }
  }
}

/** Mode depth needs a depth channel: say so rather than draw another mode. */
function checkMode(f: Fragment, m: Manifest): void {
  if (f.settings.mode === "depth" && !hasDepth(m)) {
    throw new Error(`URL fragment mode=depth: ${m.name} has no depth channel (run \`lightslab depth\` on it)`);
  }
}

function setDepthState(s: "none" | "available" | "loading" | "loaded"): void {
  api.info = { ...api.info, depth: s };
}

/** The orbit of a pinhole camera: eye at its centre, looking along +z as far as the st
 * quad's centre, up = -y, vertical field of view from fy. */
function orbitOfCamera(cam: Camera, m: Manifest): Orbit {
  const T = cam.T;
  const eye: V3 = [T[3]!, T[7]!, T[11]!];
  const z: V3 = [T[2]!, T[6]!, T[10]!];
  const c = centroid(m.slabs[0]!.st);
  const d = Math.max(1e-6, Math.hypot(c[0] - eye[0], c[1] - eye[1], c[2] - eye[2]));
  return {
    eye,
    look: [eye[0] + z[0] * d, eye[1] + z[1] * d, eye[2] + z[2] * d],
    up: [-T[1]!, -T[5]!, -T[9]!],
    fov: (2 * Math.atan((0.5 * cam.height) / cam.fy) * 180) / Math.PI,
  };
}

/** The orbit of a uv= view: eye at that uv point, looking at the st quad's centre. */
function orbitOfUv(m: Manifest, k: number, row: number, col: number, fov: number): Orbit {
  const s = m.slabs[k]!;
  const [su, ou, sv, ov] = s.uv_index_affine;
  const u = su !== 0 ? (col - ou) / su : 0.5;
  const v = sv !== 0 ? (row - ov) / sv : 0.5;
  const X = s.uv.M.map((r) => r[0]! * u + r[1]! * v + r[2]!);
  const eye: V3 = [X[0]! / X[3]!, X[1]! / X[3]!, X[2]! / X[3]!];
  return { eye, look: centroid(s.st), up: axisDirections(s.st)[1], fov };
}

async function main(): Promise<void> {
  const opts = parseOptions(window.location.search);
  if (opts.embed) document.body.classList.add("embed");
  const canvas = document.getElementById("view") as HTMLCanvasElement;
  const gl = canvas.getContext("webgl2", {
    alpha: false,
    antialias: false,
    depth: false,
    stencil: false,
    premultipliedAlpha: false,
    preserveDrawingBuffer: true,
  });
  if (!gl) throw new Error("WebGL2 is not available in this browser: the viewer needs it");
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  const hw: Limits = {
    maxTexture: gl.getParameter(gl.MAX_TEXTURE_SIZE) as number,
    maxLayers: gl.getParameter(gl.MAX_ARRAY_TEXTURE_LAYERS) as number,
    maxUnits: gl.getParameter(gl.MAX_TEXTURE_IMAGE_UNITS) as number,
  };
  const lim: Limits = {
    maxTexture: Math.min(hw.maxTexture, opts.maxTexture ?? Infinity),
    maxLayers: Math.min(hw.maxLayers, opts.maxLayers ?? Infinity),
    maxUnits: hw.maxUnits,
  };
  const frag = parseFragment(window.location.hash);
  const client = new Api(opts.api);
  setStatus("loading the manifest…");
  const m = await client.manifest();
  const plan = buildPlan(gl, m, lim);
  const total = m.bytes || 0;
  await loadData(client, plan, (b) => setStatus(`loading ${m.name}: ${(b / 2 ** 20).toFixed(1)}${total ? ` of ${(total / 2 ** 20).toFixed(1)}` : ""} MiB`));
  checkMode(frag, m);
  if (frag.settings.mode === "depth") {
    // the first frame shows mode depth: its data belongs to the load
    await loadDepth(client, plan, (b) => setStatus(`loading the depth: ${(b / 2 ** 20).toFixed(1)} MiB`));
  }
  const renderer = new Renderer(gl, plan);
  api.info = {
    name: m.name,
    kind: m.kind,
    layout: m.layout,
    slabs: m.slabs.length,
    decode: "shader",
    decoded_on_load: false,
    stages: plan.stages.map((st, j) => ({ tile: st.tile, n_codewords: m.stages[j]!.n_codewords, skipped_all_zero: st.zero })),
    prediction: plan.pred !== null,
    depth: plan.depthLoaded ? "loaded" : plan.dep ? "available" : "none",
    limits: lim,
    hardware_limits: hw,
    ...textureInfo(plan),
  };
  const viewer = new Viewer(canvas, opts, plan, renderer, client, frag);
  api.frame = () => viewer.frame();
  api.pixels = () => renderer.pixels();
  canvas.addEventListener("webglcontextlost", (e) => {
    e.preventDefault();
    fail(new Error("the WebGL context was lost (GPU reset, out of memory, or a frame took too long): reload the page"));
  });
  viewer.frame();
  if (gl.isContextLost()) throw new Error("the WebGL context was lost while drawing the first frame (it took too long, or the GPU ran out of memory)");
  const err = gl.getError();
  if (err !== gl.NO_ERROR && !gl.isContextLost()) throw new Error(`WebGL error 0x${err.toString(16)} while uploading or drawing`);
  viewer.start();
  resolveReady();
}

main().catch(fail);
