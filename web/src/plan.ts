// What goes into GPU memory: the compressed form itself (stage 2 of the paper's decoding
// runs in the fragment shader), or the raw st images, and, on demand, the per-sample depth
// of mode depth. Builds the stores within the limits, downloads every array and uploads it.

import { Api } from "./api";
import { LimitError, Store, type Limits } from "./stores";
import { hasDepth, type Manifest } from "./types";

export interface StagePlan {
  tile: [number, number, number, number]; // V, U, T, S
  n: number; // samples per tile
  cbBase: number; // first element of the stage's codebook in the codebook store
  zero: boolean; // an all-zero codebook (warp files: no residual) is not read at all
  idxBase: number[]; // per slab: first element of its index grid
  grid: [number, number, number, number][]; // per slab: NVt, NUt, NTt, NSt
  srOff: number[]; // per slab: offsets of shift_row / shift_col in the table store
  scOff: number[];
}

export interface PredPlan {
  lbu: number; // log2 block_uv
  lbs: number; // log2 block_st
  dZero: number;
  step: number; // phase_step
  entBase: number[];
  grid: [number, number, number, number][]; // NVb, NUb, NTb, NSb
  refUvOff: number[]; // per slab: (rv, ru) pairs in the table store
}

export interface Plan {
  m: Manifest;
  images: Store | null; // raw views, or the prediction's reference views
  imgBase: number[]; // per slab: first image (atlas)
  imgElem: number[]; // per slab: first element (linear image layout)
  cb: Store | null;
  idx: Store | null;
  ent: Store | null;
  tab: Store;
  tabData: Int32Array;
  capOff: number[]; // per slab: captured flags (one per view) in the table store
  stages: StagePlan[];
  pred: PredPlan | null;
  /** (disparity, confidence) per sample of the slabs with depth, float32; planned (its
   * texture units reserved) with the rest but downloaded only when mode depth is shown */
  dep: Store | null;
  depBase: number[]; // per slab: first sample in the depth store, -1 without depth
  depthLoaded: boolean;
  stores: Store[];
}

const prod = (a: number[]): number => a.reduce((s, x) => s * x, 1);

export function buildPlan(gl: WebGL2RenderingContext, m: Manifest, lim: Limits): Plan {
  const slabs = m.slabs;
  const vq = m.kind === "vq";
  if (!vq && m.kind !== "raw") throw new Error(`unknown light-field kind ${JSON.stringify(m.kind)}`);
  const nt = Math.max(...slabs.map((s) => s.shape[2]));
  const ns = Math.max(...slabs.map((s) => s.shape[3]));
  // table store: captured flags, then shifts, then reference uv indices
  const tab: number[] = [];
  const capOff = slabs.map((s) => {
    const o = tab.length;
    for (let i = 0; i < s.shape[0] * s.shape[1]; i++) tab.push(s.captured?.[i] === "0" ? 0 : 1);
    return o;
  });
  let images: Store | null = null;
  const imgBase: number[] = [];
  const imgElem: number[] = [];
  const imageStore = (name: string, counts: number[]): Store => {
    let img = 0;
    let el = 0;
    slabs.forEach((s, k) => {
      imgBase.push(img);
      imgElem.push(el);
      img += counts[k]!;
      el += counts[k]! * s.shape[2] * s.shape[3];
    });
    return new Store(gl, name, "u8x3", img, lim, { nt, ns, elements: el });
  };
  if (!vq) images = imageStore("img", slabs.map((s) => s.shape[0] * s.shape[1]));
  const stages: StagePlan[] = [];
  let cb: Store | null = null;
  let idx: Store | null = null;
  let ent: Store | null = null;
  let pred: PredPlan | null = null;
  if (vq) {
    if (!m.stages?.length) throw new Error("lightfield.json: a VQ light field without stages");
    let cbN = 0;
    let idxN = 0;
    m.stages.forEach((st, j) => {
      const n = prod(st.tile);
      const p: StagePlan = { tile: st.tile, n, cbBase: cbN, zero: false, idxBase: [], grid: st.grid, srOff: [], scOff: [] };
      cbN += st.n_codewords * n;
      slabs.forEach((s, k) => {
        p.idxBase.push(idxN);
        idxN += prod(st.grid[k]!);
        p.srOff.push(tab.length);
        for (let i = 0; i < s.shape[0]; i++) tab.push(st.shift_row?.[k]?.[i] ?? 0);
        p.scOff.push(tab.length);
        for (let i = 0; i < s.shape[1]; i++) tab.push(st.shift_col?.[k]?.[i] ?? 0);
      });
      if (n > 65535 || j > 16) throw new Error(`stage ${j}: tile of ${n} samples is too large`);
      stages.push(p);
    });
    cb = new Store(gl, "cb", "i16x3", cbN, lim);
    idx = new Store(gl, "idx", "u16", idxN, lim);
    const pr = m.prediction;
    if (pr) {
      let entN = 0;
      const entBase = pr.grid.map((g) => {
        const o = entN;
        entN += prod(g);
        return o;
      });
      const refUvOff = slabs.map((_, k) => {
        const o = tab.length;
        for (const [rv, ru] of pr.ref_uv[k]!) tab.push(rv, ru);
        return o;
      });
      pred = {
        lbu: Math.log2(pr.block_uv),
        lbs: Math.log2(pr.block_st),
        dZero: Math.floor((pr.n_disp - 1) / 2),
        step: pr.phase_step,
        entBase,
        grid: pr.grid,
        refUvOff,
      };
      ent = new Store(gl, "ent", "u16", entN, lim);
      images = imageStore("ref", slabs.map((_, k) => pr.ref_uv[k]!.length));
    }
  }
  const tabStore = new Store(gl, "tab", "i32", tab.length, lim);
  let depN = 0;
  const depBase = slabs.map((s) => {
    if (s.depth !== true) return -1;
    const o = depN;
    depN += prod(s.shape);
    return o;
  });
  const dep = hasDepth(m) ? new Store(gl, "dep", "f32x2", depN, lim) : null;
  const stores = [images, cb, idx, ent, tabStore, dep].filter((s): s is Store => s !== null);
  const units = stores.reduce((s, x) => s + x.nArrays, 0);
  if (units > lim.maxUnits) {
    const mib = (stores.reduce((s, x) => s + x.bytes, 0) / 2 ** 20).toFixed(1);
    throw new LimitError(
      `${m.name}: too large for this GPU's limits: ${mib} MiB would need ${units} texture arrays ` +
        `(${stores.map((s) => `${s.name} ${s.nArrays}`).join(", ")}) but only ${lim.maxUnits} texture units ` +
        `are available (max texture ${lim.maxTexture}, ${lim.maxLayers} layers)`,
    );
  }
  return { m, images, imgBase, imgElem, cb, idx, ent, tab: tabStore, tabData: Int32Array.from(tab), capOff, stages, pred, dep, depBase, depthLoaded: false, stores };
}

/** Download every array the plan needs and upload it; `progress` gets bytes so far. */
export async function loadData(api: Api, plan: Plan, progress: (bytes: number) => void): Promise<void> {
  let got = 0;
  const fetchB = async (path: string, n: number): Promise<ArrayBuffer> => {
    const b = await api.bytes(path, n);
    got += n;
    progress(got);
    return b;
  };
  for (const s of plan.stores) if (s !== plan.dep) s.allocate();
  plan.tab.uploadLinear(0, plan.tabData);
  const { m } = plan;
  if (m.kind === "raw") {
    for (let k = 0; k < m.slabs.length; k++) {
      const [nv, nu, nt, ns] = m.slabs[k]!.shape;
      const b = new Uint8Array(await fetchB(`raw/${k}.bin`, nv * nu * nt * ns * 3));
      uploadViews(plan, k, [...Array(nv * nu).keys()], b);
    }
    return;
  }
  for (let j = 0; j < plan.stages.length; j++) {
    const st = plan.stages[j]!;
    const K = m.stages[j]!.n_codewords;
    const cbv = new Int16Array(await fetchB(`stage/${j}/codebook.bin`, K * st.n * 6));
    st.zero = cbv.every((v) => v === 0);
    plan.cb!.uploadLinear(st.cbBase, cbv);
    for (let k = 0; k < m.slabs.length; k++) {
      const g = st.grid[k]!;
      const iv = new Uint16Array(await fetchB(`stage/${j}/indices/${k}.bin`, prod(g) * 2));
      if (iv.some((c) => c >= K)) throw new Error(`stage ${j}, slab ${k}: an index beyond the ${K} codewords`);
      plan.idx!.uploadLinear(st.idxBase[k]!, iv);
    }
  }
  const pr = plan.pred;
  if (pr && m.prediction) {
    for (let k = 0; k < m.slabs.length; k++) {
      const [, , nt, ns] = m.slabs[k]!.shape;
      const R = m.prediction.ref_uv[k]!.length;
      const refs = new Uint8Array(await fetchB(`prediction/${k}/refs.bin`, R * nt * ns * 3));
      for (let r = 0; r < R; r++) {
        plan.images!.uploadImage(plan.imgBase[k]! + r, plan.imgElem[k]! + r * nt * ns, refs.subarray(r * nt * ns * 3, (r + 1) * nt * ns * 3), nt, ns);
      }
      const e = new Uint16Array(await fetchB(`prediction/${k}/entries.bin`, prod(pr.grid[k]!) * 2));
      plan.ent!.uploadLinear(pr.entBase[k]!, e);
    }
  }
}

/** Download and upload the depth of every slab that has one (`api/depth/{k}.bin`, float32
 * (NV, NU, NT, NS, 2)); `progress` gets bytes so far. */
export async function loadDepth(api: Api, plan: Plan, progress: (bytes: number) => void): Promise<void> {
  const dep = plan.dep;
  if (!dep) throw new Error(`${plan.m.name} has no depth channel (run \`lightslab depth\` on it): mode depth needs one`);
  if (plan.depthLoaded) return;
  if (!dep.textures.length) dep.allocate();
  let got = 0;
  for (let k = 0; k < plan.m.slabs.length; k++) {
    const base = plan.depBase[k]!;
    if (base < 0) continue;
    const n = prod(plan.m.slabs[k]!.shape);
    const d = new Float32Array(await api.bytes(`depth/${k}.bin`, n * 8));
    dep.uploadLinear(base, d);
    got += n * 8;
    progress(got);
  }
  plan.depthLoaded = true;
}

/** Upload views `ids` (row-major view numbers) of raw slab `k` from `data` (n, NT, NS, 3). */
export function uploadViews(plan: Plan, k: number, ids: number[], data: Uint8Array): void {
  const [, , nt, ns] = plan.m.slabs[k]!.shape;
  const n = nt * ns * 3;
  ids.forEach((v, i) => {
    plan.images!.uploadImage(plan.imgBase[k]! + v, plan.imgElem[k]! + v * nt * ns, data.subarray(i * n, (i + 1) * n), nt, ns);
  });
}

/** Mark views captured in the table store. */
export function setCaptured(plan: Plan, k: number, captured: string): void {
  const o = plan.capOff[k]!;
  const nv = plan.m.slabs[k]!.shape[0] * plan.m.slabs[k]!.shape[1];
  const flags = new Int32Array(nv);
  for (let i = 0; i < nv; i++) flags[i] = captured[i] === "0" ? 0 : 1;
  plan.tabData.set(flags, o);
  plan.tab.uploadLinear(o, flags);
}

/** What is in GPU memory now (the depth store once it was loaded). */
export function textureInfo(plan: Plan): Record<string, unknown> {
  const stores = plan.stores.filter((s) => s !== plan.dep || plan.depthLoaded);
  return {
    texture_bytes: stores.reduce((s, x) => s + x.bytes, 0),
    texture_arrays: stores.reduce((s, x) => s + x.nArrays, 0),
    texture_layers: stores.reduce((s, x) => s + x.nLayers, 0),
    stores: stores.map((s) => s.info()),
  };
}
