// The URL: query parameters (page options) and the fragment (what is shown), see
// docs/viewer-api.md. `#uv=` and `#cam=` name a view exactly as `lightslab render` does;
// otherwise the fragment holds the interactive camera, so a copied URL shows the same view.

import type { Orbit, V3 } from "./geometry";
import { MODES, type Camera, type Mode } from "./types";

export interface Options {
  embed: boolean;
  api: string;
  maxTexture: number | null;
  maxLayers: number | null;
  continuous: boolean; // draw every animation frame (for frame-rate measurements)
}

export function parseOptions(search: string): Options {
  const q = new URLSearchParams(search);
  const num = (k: string): number | null => {
    const v = q.get(k);
    if (v === null) return null;
    const n = Number(v);
    if (!Number.isInteger(n) || n < 1) throw new Error(`query parameter ${k}=${v}: expected a positive integer`);
    return n;
  };
  const flag = (k: string): boolean => ["1", "true", "yes", ""].includes(q.get(k) ?? "no");
  return {
    embed: flag("embed"),
    api: q.get("api") ?? "api/",
    maxTexture: num("max_texture"),
    maxLayers: num("max_layers"),
    continuous: flag("continuous"),
  };
}

export interface Settings {
  mode: Mode;
  disparity: number;
  aperture: number;
  outline: boolean;
}

export type ViewSpec =
  | { kind: "uv"; row: number; col: number; slab: number }
  | { kind: "cam"; cam: Camera }
  | { kind: "orbit"; orbit: Orbit | null };

export interface Fragment {
  view: ViewSpec;
  settings: Settings;
}

function numbers(s: string, n: number, what: string): number[] {
  const v = s.split(",").map((x) => Number(x));
  if (v.length !== n || v.some((x) => !Number.isFinite(x))) {
    throw new Error(`URL fragment ${what}=${s}: expected ${n} comma-separated numbers`);
  }
  return v;
}

export function parseFragment(hash: string): Fragment {
  const q = new URLSearchParams(hash.replace(/^#/, ""));
  const mode = (q.get("mode") ?? "uvst") as Mode;
  if (!MODES.includes(mode)) throw new Error(`URL fragment mode=${mode}: choose one of ${MODES.join(", ")}`);
  const disparity = Number(q.get("disparity") ?? "0");
  if (!Number.isFinite(disparity)) throw new Error("URL fragment disparity: must be a finite number");
  const aperture = Number(q.get("aperture") ?? "1");
  if (!Number.isInteger(aperture) || aperture < 1) throw new Error(`URL fragment aperture=${q.get("aperture")}: must be a positive integer`);
  const settings: Settings = { mode, disparity, aperture, outline: q.get("outline") === "1" };
  const uv = q.get("uv");
  const cam = q.get("cam");
  if (uv !== null) {
    const [row, col] = numbers(uv, 2, "uv") as [number, number];
    const slab = Number(q.get("slab") ?? "0");
    if (!Number.isInteger(slab) || slab < 0) throw new Error(`URL fragment slab=${q.get("slab")}: must be a slab number`);
    return { view: { kind: "uv", row, col, slab }, settings };
  }
  if (cam !== null) {
    const v = numbers(cam, 18, "cam");
    const [fx, fy, cx, cy, width, height] = v as [number, number, number, number, number, number];
    if (!(fx > 0 && fy > 0) || !Number.isInteger(width) || !Number.isInteger(height) || width < 1 || height < 1) {
      throw new Error("URL fragment cam=: fx, fy must be positive, W and H positive integers");
    }
    const T = [...v.slice(6, 18), 0, 0, 0, 1];
    return { view: { kind: "cam", cam: { fx, fy, cx, cy, width, height, T } }, settings };
  }
  const eye = q.get("eye");
  const look = q.get("look");
  if (eye !== null && look !== null) {
    const orbit: Orbit = {
      eye: numbers(eye, 3, "eye") as V3,
      look: numbers(look, 3, "look") as V3,
      up: numbers(q.get("up") ?? "0,-1,0", 3, "up") as V3,
      fov: Number(q.get("fov") ?? "40"),
    };
    if (!(orbit.fov > 0 && orbit.fov < 180)) throw new Error("URL fragment fov: must lie in (0, 180) degrees");
    return { view: { kind: "orbit", orbit }, settings };
  }
  return { view: { kind: "orbit", orbit: null }, settings };
}

const fmt = (x: number): string => String(Number(x.toPrecision(12)));

export function formatFragment(f: Fragment): string {
  const q: string[] = [];
  const v = f.view;
  if (v.kind === "uv") q.push(`uv=${fmt(v.row)},${fmt(v.col)}`);
  else if (v.kind === "cam") {
    const c = v.cam;
    q.push(`cam=${[c.fx, c.fy, c.cx, c.cy, c.width, c.height, ...c.T.slice(0, 12)].map(fmt).join(",")}`);
  } else if (v.orbit) {
    const o = v.orbit;
    q.push(`eye=${o.eye.map(fmt).join(",")}`, `look=${o.look.map(fmt).join(",")}`, `up=${o.up.map(fmt).join(",")}`, `fov=${fmt(o.fov)}`);
  }
  const s = f.settings;
  q.push(`mode=${s.mode}`, `disparity=${fmt(s.disparity)}`, `aperture=${s.aperture}`);
  if (v.kind === "uv") q.push(`slab=${v.slab}`);
  if (s.outline) q.push("outline=1");
  return `#${q.join("&")}`;
}
