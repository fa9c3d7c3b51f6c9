// The manifest of docs/viewer-api.md (`GET api/lightfield.json`).

export type Mat = number[][];

export interface QuadJson {
  plane: number[]; // (4,): plane . X = 0
  M: Mat; // (4, 3): texture (a, b, 1) -> homogeneous world point
  M_inv: Mat; // (3, 4)
  tex_edges: Mat; // (4, 3): >= 0 inside
  corners_xyzw: Mat; // (4, 4)
}

export interface SlabJson {
  name: string;
  shape: [number, number, number, number]; // NV, NU, NT, NS
  uv: QuadJson;
  st: QuadJson;
  uv_index_affine: [number, number, number, number];
  st_index_affine: [number, number, number, number];
  disparity_signs: [number, number]; // sigma_col, sigma_row (the prediction's integer signs)
  disparity_steps: [number, number]; // st col/row shift per uv step per unit disparity
  uv_side_of_st: number;
  captured: string;
  depth?: boolean; // api/depth/{k}.bin serves this slab's per-sample depth
}

export interface StageJson {
  tile: [number, number, number, number]; // V, U, T, S
  n_codewords: number;
  shift_row: number[][];
  shift_col: number[][];
  grid: [number, number, number, number][];
}

export interface PredictionJson {
  block_uv: number;
  block_st: number;
  n_disp: number;
  phase_step: number;
  ref_uv: [number, number][][];
  grid: [number, number, number, number][];
}

export interface Manifest {
  format: string;
  version: number;
  name: string;
  kind: "raw" | "vq";
  layout: string;
  background_rgb: [number, number, number];
  live: boolean;
  revision: number;
  views_in: number;
  views_total: number;
  bytes: number;
  slabs: SlabJson[];
  stages: StageJson[];
  prediction: PredictionJson | null;
  depth_bytes?: number; // what the depth of every slab with depth downloads
  depth_model?: DepthModel;
}

/** The CPU kernel's constants of mode depth (lightslab/viewer/_kernels.py). */
export interface DepthModel {
  fixed_point_iters: number;
  vis_sigma: number;
}

export const hasDepth = (m: Manifest): boolean => m.slabs.some((s) => s.depth === true);

export type Mode = "nearest" | "uv" | "uvst" | "depth";
export const MODES: Mode[] = ["nearest", "uv", "uvst", "depth"];

/** A pinhole camera as lightslab.lightfield.PinholeCamera: x right, y down, z forward;
 * pixel (0, 0) is the centre of the top-left pixel; T maps camera to world (row-major 4x4). */
export interface Camera {
  fx: number;
  fy: number;
  cx: number;
  cy: number;
  width: number;
  height: number;
  T: number[]; // 16 numbers, row-major
}
