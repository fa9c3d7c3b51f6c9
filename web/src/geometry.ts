// Per-camera geometry in float64 (JS numbers), a port of lightslab's slab_pixel_map and
// slab_params (lightslab/lightfield/_camera.py, lightslab/viewer/_render.py): the shader
// only evaluates the resulting projective maps and divides per pixel.

import type { Camera, Mat, QuadJson, SlabJson } from "./types";

export type V3 = [number, number, number];

export const dot = (a: number[], b: number[]): number => a.reduce((s, x, i) => s + x * (b[i] ?? 0), 0);
export const sub = (a: V3, b: V3): V3 => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
export const add = (a: V3, b: V3): V3 => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
export const scale = (a: V3, s: number): V3 => [a[0] * s, a[1] * s, a[2] * s];
export const norm = (a: V3): number => Math.hypot(a[0], a[1], a[2]);
export const unit = (a: V3): V3 => scale(a, 1 / norm(a));
export const cross = (a: V3, b: V3): V3 => [
  a[1] * b[2] - a[2] * b[1],
  a[2] * b[0] - a[0] * b[2],
  a[0] * b[1] - a[1] * b[0],
];

/** (r x k) @ (k x c). */
function matmul(A: Mat, B: Mat): Mat {
  return A.map((row) => B[0]!.map((_, j) => row.reduce((s, a, i) => s + a * B[i]![j]!, 0)));
}

const maxAbs = (A: Mat): number => Math.max(...A.flat().map(Math.abs));

/** T_world_cam (row-major 4x4) for a camera at `eye` looking at `target`; `up` is the
 * world direction that appears upwards in the image (the camera's -y), as look_at. */
export function lookAt(eye: V3, target: V3, up: V3): number[] | null {
  const z = unit(sub(target, eye));
  const xr = cross(scale(up, -1), z);
  if (!(norm(xr) > 1e-12) || !Number.isFinite(z[0])) return null;
  const x = unit(xr);
  const y = cross(z, x);
  return [x[0], y[0], z[0], eye[0], x[1], y[1], z[1], eye[1], x[2], y[2], z[2], eye[2], 0, 0, 0, 1];
}

/** Camera-dependent parameters of one slab (the kernel's P row), float64. */
export interface SlabParams {
  auv: number[]; // 9: rows 0-1 give continuous (iu, iv) indices, row 2 the homogeneous w
  ast: number[]; // 9: likewise (col, row)
  g: number[]; // 3: orientation test
  euv: number[]; // 12: uv edge lines composed with the pixel map
  est: number[]; // 12
  aSign: number; // sign of C . st plane
  culled: boolean;
}

function quadMap(C: number[], D: Mat, q: QuadJson): { mat: Mat; a: number; beta: number[] } {
  const a = dot(C, q.plane);
  // N = (C p^T - a I) D: homogeneous point where the pixel's ray meets the plane
  const N = [0, 1, 2, 3].map((i) =>
    [0, 1, 2].map((j) => {
      let s = 0;
      for (let r = 0; r < 4; r++) s += (C[i]! * q.plane[r]! - (i === r ? a : 0)) * D[r]![j]!;
      return s;
    }),
  );
  const beta = [0, 1, 2].map((j) => [0, 1, 2, 3].reduce((s, r) => s + q.plane[r]! * D[r]![j]!, 0));
  return { mat: matmul(q.M_inv, N), a, beta };
}

function indexMap(A: Mat, s0: number, o0: number, s1: number, o1: number): number[] {
  return [
    ...A[0]!.map((v, j) => s0 * v + o0 * A[2]![j]!),
    ...A[1]!.map((v, j) => s1 * v + o1 * A[2]![j]!),
    ...A[2]!,
  ];
}

/** slab_pixel_map + slab_params for pixel coordinates offset by (ox, oy): the maps take
 * (x - ox, y - oy, 1), which keeps float32 evaluation in the shader well conditioned. */
export function slabParams(cam: Camera, slab: SlabJson, ox: number, oy: number): SlabParams {
  const T = cam.T;
  const C = [T[3]!, T[7]!, T[11]!, 1];
  const Kinv: Mat = [
    [1 / cam.fx, 0, -cam.cx / cam.fx],
    [0, 1 / cam.fy, -cam.cy / cam.fy],
    [0, 0, 1],
  ];
  const R: Mat = [0, 1, 2].map((i) => [T[4 * i]!, T[4 * i + 1]!, T[4 * i + 2]!]);
  const shift: Mat = [
    [1, 0, ox],
    [0, 1, oy],
    [0, 0, 1],
  ];
  const D: Mat = [...matmul(matmul(R, Kinv), shift), [0, 0, 0]];
  const u = quadMap(C, D, slab.uv);
  const s = quadMap(C, D, slab.st);
  const g = [0, 1, 2].map((j) => u.a * s.beta[j]! - s.a * u.beta[j]!);
  const Auv = u.mat.map((r) => r.map((v) => v / maxAbs(u.mat)));
  const Ast = s.mat.map((r) => r.map((v) => v / maxAbs(s.mat)));
  const gs = Math.max(...g.map(Math.abs), 1e-300);
  const [su, ou, sv, ov] = slab.uv_index_affine;
  const [ss, os, st, ot] = slab.st_index_affine;
  return {
    auv: indexMap(Auv, su, ou, sv, ov),
    ast: indexMap(Ast, ss, os, st, ot),
    g: g.map((v) => v / gs),
    euv: matmul(slab.uv.tex_edges, Auv).flat(),
    est: matmul(slab.st.tex_edges, Ast).flat(),
    aSign: Math.sign(s.a),
    culled: s.a * slab.uv_side_of_st < 0 || s.a === 0,
  };
}

// -- quads ---------------------------------------------------------------------------------
function texToXyzw(q: QuadJson, a: number, b: number): number[] {
  return q.M.map((r) => r[0]! * a + r[1]! * b + r[2]!);
}

/** Texture coordinates of the corners: M_inv applied to each corner. */
function cornerTex(q: QuadJson): [number, number][] {
  return q.corners_xyzw.map((X) => {
    const h = q.M_inv.map((r) => dot(r, X));
    return [h[0]! / h[2]!, h[1]! / h[2]!];
  });
}

export const atInfinity = (q: QuadJson): boolean => q.corners_xyzw.every((X) => X[3] === 0);

/** The point at the texture centroid, as a 3D point (finite quads). */
export function centroid(q: QuadJson): V3 {
  const t = cornerTex(q);
  const a = t.reduce((s, p) => s + p[0], 0) / 4;
  const b = t.reduce((s, p) => s + p[1], 0) / 4;
  const X = texToXyzw(q, a, b);
  return [X[0]! / X[3]!, X[1]! / X[3]!, X[2]! / X[3]!];
}

/** World directions of increasing a and b at the texture centroid (finite quads). */
export function axisDirections(q: QuadJson): [V3, V3] {
  const t = cornerTex(q);
  const a = t.reduce((s, p) => s + p[0], 0) / 4;
  const b = t.reduce((s, p) => s + p[1], 0) / 4;
  const h = 1e-6;
  const pt = (x: number, y: number): V3 => {
    const X = texToXyzw(q, x, y);
    return [X[0]! / X[3]!, X[1]! / X[3]!, X[2]! / X[3]!];
  };
  return [unit(sub(pt(a + h, b), pt(a - h, b))), unit(sub(pt(a, b + h), pt(a, b - h)))];
}

export const cornerPoints = (q: QuadJson): V3[] =>
  q.corners_xyzw.map((X) => [X[0]! / X[3]!, X[1]! / X[3]!, X[2]! / X[3]!]);

/** The interactive camera: eye, look-at point, up, vertical field of view (degrees). */
export interface Orbit {
  eye: V3;
  look: V3;
  up: V3;
  fov: number;
}

/** The default view (as lightslab's orbit path): from the centre of the first finite slab's
 * uv quad towards its st quad's centre, "up" the st plane's +t, the field of view just
 * covering the st quad (8 % margin). */
export function defaultOrbit(slabs: SlabJson[], aspect: number): Orbit {
  const s = slabs.find((x) => !atInfinity(x.uv) && !atInfinity(x.st)) ?? slabs[0]!;
  const eye = centroid(s.uv);
  const look = centroid(s.st);
  const up = axisDirections(s.st)[1];
  const T = lookAt(eye, look, up);
  let fov = 40;
  if (T) {
    let tx = 1e-6;
    let ty = 1e-6;
    for (const p of cornerPoints(s.st)) {
      const d = sub(p, eye);
      const c = [0, 1, 2].map((i) => d[0] * T[i]! + d[1] * T[4 + i]! + d[2] * T[8 + i]!);
      const z = Math.max(c[2]!, 1e-9);
      tx = Math.max(tx, Math.abs(c[0]!) / z);
      ty = Math.max(ty, Math.abs(c[1]!) / z);
    }
    const tanY = 1.08 * Math.max(ty, tx / aspect);
    fov = (2 * Math.atan(tanY) * 180) / Math.PI;
  }
  return { eye, look, up, fov };
}

/** Pinhole camera of an orbit for a W x H canvas: fx = fy from the vertical field of view,
 * principal point at the image centre. */
export function orbitCamera(o: Orbit, width: number, height: number): Camera | null {
  const T = lookAt(o.eye, o.look, o.up);
  if (!T) return null;
  const f = (0.5 * height) / Math.tan((o.fov * Math.PI) / 360);
  return { fx: f, fy: f, cx: (width - 1) / 2, cy: (height - 1) / 2, width, height, T };
}

/** Homogeneous clip coordinates of a homogeneous world point (for the outline overlay):
 * pixel centres map to the canvas' pixel centres, points behind the camera get w < 0. */
export function clipOf(cam: Camera, X: number[]): [number, number, number, number] {
  const T = cam.T;
  const w = X[3]!;
  const d = [X[0]! - T[3]! * w, X[1]! - T[7]! * w, X[2]! - T[11]! * w];
  const c = [0, 1, 2].map((i) => d[0]! * T[i]! + d[1]! * T[4 + i]! + d[2]! * T[8 + i]!);
  const zc = c[2]!;
  const px = cam.fx * c[0]! + (cam.cx + 0.5) * zc;
  const py = cam.fy * c[1]! + (cam.cy + 0.5) * zc;
  return [(2 * px) / cam.width - zc, zc - (2 * py) / cam.height, 0, zc];
}
