// The fragment shader, generated for one light field: ownership of each pixel among the
// slabs, interpolation exactly as lightslab/viewer/_kernels.py (float path _sample/_interp,
// the integer fast paths of pinhole views focused on st, and mode depth's _depth_sample),
// and the sample fetch of the light field's layout (raw images, or VQ stages plus the
// four-tap view prediction) with texelFetch on integer textures.

import type { Plan } from "./plan";

const ints = (a: number[]): string => `int[](${a.map((x) => String(Math.trunc(x))).join(", ")})`;

/** GLSL of the view context and the tap: `Ctx view_ctx(int k, int iv, int iu)` does the
 * per-view part of the addressing once, `uvec3 tap(Ctx c, int row, int col)` one sample. */
function fetchCode(p: Plan): string {
  const K = p.m.slabs.length;
  const nt = ints(p.m.slabs.map((s) => s.shape[2]));
  const ns = ints(p.m.slabs.map((s) => s.shape[3]));
  const nu = ints(p.m.slabs.map((s) => s.shape[1]));
  const out: string[] = [`const int NT_[${K}] = ${nt};`, `const int NS_[${K}] = ${ns};`, `const int NU_[${K}] = ${nu};`];
  out.push(`const int CAP[${K}] = ${ints(p.capOff)};`);
  out.push(p.tab.glsl());
  out.push(`bool captured(int k, int iv, int iu) { return fetch_tab(CAP[k] + iv * NU_[k] + iu).r != 0; }`);
  const img = p.images;
  if (img) {
    out.push(img.glsl());
    out.push(`const int IMG[${K}] = ${ints(p.imgBase)};`, `const int IEL[${K}] = ${ints(p.imgElem)};`);
    // image `i` of slab k (a raw view, or a reference view)
    out.push(
      img.atlas
        ? `uvec3 image_px(int k, int i, int row, int col) { return fetch_${img.name}(IMG[k] + i, row, col).rgb; }`
        : `uvec3 image_px(int k, int i, int row, int col) { return fetch_${img.name}(IEL[k] + (i * NT_[k] + row) * NS_[k] + col).rgb; }`,
    );
  }
  if (p.m.kind === "raw") {
    out.push(`struct Ctx { int k; int view; };
Ctx view_ctx(int k, int iv, int iu) { return Ctx(k, iv * NU_[k] + iu); }
uvec3 tap(Ctx c, int row, int col) { return image_px(c.k, c.view, row, col); }`);
    return out.join("\n");
  }
  out.push(p.cb!.glsl(), p.idx!.glsl());
  const fields: string[] = ["int k;", "int iv;", "int iu;"];
  const ctx: string[] = [];
  const taps: string[] = [];
  const after: string[] = []; // code that needs the Ctx struct
  p.stages.forEach((st, j) => {
    if (st.zero) return;
    const [V, U, T, S] = st.tile;
    out.push(
      `const int IB${j}[${K}] = ${ints(st.idxBase)};`,
      `const int NUT${j}[${K}] = ${ints(st.grid.map((g) => g[1]))};`,
      `const int NTT${j}[${K}] = ${ints(st.grid.map((g) => g[2]))};`,
      `const int NST${j}[${K}] = ${ints(st.grid.map((g) => g[3]))};`,
      `const int SR${j}[${K}] = ${ints(st.srOff)};`,
      `const int SC${j}[${K}] = ${ints(st.scOff)};`,
    );
    // one ivec4 per stage: (the view's tile row, its codeword offset base, shift_row, shift_col)
    fields.push(`ivec4 s${j};`);
    // tile addressing: sample (iv, iu, row + shift_row[iv], col + shift_col[iu]) of the
    // stage's tiled grid; the view's part of the tile index and offset is done once
    ctx.push(`  c.s${j} = ivec4(((iv / ${V}) * NUT${j}[k] + iu / ${U}) * NTT${j}[k],
    ${st.cbBase} + ((iv % ${V}) * ${U} + iu % ${U}) * ${T * S}, fetch_tab(SR${j}[k] + iv).r, fetch_tab(SC${j}[k] + iu).r);`);
    taps.push(`  int tr${j} = row + c.s${j}.z;
  int tc${j} = col + c.s${j}.w;
  int code${j} = int(fetch_idx(IB${j}[c.k] + (c.s${j}.x + tr${j} / ${T}) * NST${j}[c.k] + tc${j} / ${S}).r);
  acc += fetch_cb(c.s${j}.y + code${j} * ${st.n} + (tr${j} % ${T}) * ${S} + tc${j} % ${S}).rgb;`);
  });
  const pr = p.pred;
  if (pr && p.m.prediction) {
    out.push(p.ent!.glsl());
    const sig = p.m.slabs.map((s) => s.disparity_signs);
    out.push(
      `const int EB[${K}] = ${ints(pr.entBase)};`,
      `const int NUB[${K}] = ${ints(pr.grid.map((g) => g[1]))};`,
      `const int NTB[${K}] = ${ints(pr.grid.map((g) => g[2]))};`,
      `const int NSB[${K}] = ${ints(pr.grid.map((g) => g[3]))};`,
      `const int RUV[${K}] = ${ints(pr.refUvOff)};`,
      `const int GCOL[${K}] = ${ints(sig.map((s) => s[0]))};`,
      `const int GROW[${K}] = ${ints(sig.map((s) => s[1]))};`,
    );
    fields.push("int pe;");
    ctx.push(`  c.pe = ((iv >> ${pr.lbu}) * NUB[k] + (iu >> ${pr.lbu})) * NTB[k];`);
    const h = pr.step >> 1;
    const mask = ~(pr.step - 1);
    // _vqpred.pred_at: shifts in quarter pixels rounded to the phase step (floor division,
    // which & ~(step - 1) is in two's complement), the position clamped to the image, the
    // four taps blended in integers
    after.push(`ivec3 predict(Ctx c, int row, int col) {
  int e = int(fetch_ent(EB[c.k] + (c.pe + (row >> ${pr.lbs})) * NSB[c.k] + (col >> ${pr.lbs})).r);
  int r = e >> 8;
  int dq = (e & 255) - ${pr.dZero};
  int rv = fetch_tab(RUV[c.k] + 2 * r).r;
  int ru = fetch_tab(RUV[c.k] + 2 * r + 1).r;
  int sqr = (GROW[c.k] * dq * (c.iv - rv) + ${h}) & ${mask};
  int sqc = (GCOL[c.k] * dq * (c.iu - ru) + ${h}) & ${mask};
  int nt = NT_[c.k];
  int ns = NS_[c.k];
  int y = clamp(row * 4 - sqr, 0, 4 * (nt - 1));
  int x = clamp(col * 4 - sqc, 0, 4 * (ns - 1));
  int fy = y & 3;
  int fx = x & 3;
  int y0 = y >> 2;
  int x0 = x >> 2;
  int y1 = min(y0 + 1, nt - 1);
  int x1 = min(x0 + 1, ns - 1);
  ivec3 top = ivec3(image_px(c.k, r, y0, x0)) * (4 - fx) + ivec3(image_px(c.k, r, y0, x1)) * fx;
  ivec3 bot = ivec3(image_px(c.k, r, y1, x0)) * (4 - fx) + ivec3(image_px(c.k, r, y1, x1)) * fx;
  return (top * (4 - fy) + bot * fy + 8) >> 4;
}`);
    taps.push("  acc += predict(c, row, col);");
  }
  out.push(`struct Ctx { ${fields.join(" ")} };`, ...after, `Ctx view_ctx(int k, int iv, int iu) {
  Ctx c;
  c.k = k;
  c.iv = iv;
  c.iu = iu;
${ctx.join("\n")}
  return c;
}
uvec3 tap(Ctx c, int row, int col) {
  ivec3 acc = ivec3(0);
${taps.join("\n")}
  return uvec3(clamp(acc, 0, 255));
}`);
  return out.join("\n");
}

/** What a shader program is specialised for. Each variant holds only its own path: a
 * software rasteriser (SwiftShader) runs both sides of branches on uniforms, so folding
 * them at compile time makes frames several times faster there. */
export interface Variant {
  grid: boolean; // the view from a uv position of one slab, sampled on its st grid
  mode: number; // 0 nearest, 1 uv, 2 uvst, 3 depth
  // modes 0-2: camera view, pinhole aperture, focal plane on st: the integer paths;
  // mode 3: focal plane on st (its fall-back to uvst takes the integer path)
  fast: boolean;
  partial: boolean; // some views not captured yet: their weights are dropped
}

export const variantKey = (v: Variant): string => `${+v.grid}${v.mode}${+v.fast}${+v.partial}`;

/** Mode depth: _kernels._depth_sample, line by line. The four neighbouring uv samples each
 * propose the disparity of the point they see on the ray (one fixed-point step on their
 * own disparity map); the front-most proposal that agrees with itself and is trusted wins;
 * each neighbour is read st-bilinearly where it sees that point, weighted by its uv
 * weight times a visibility weight 1 / (1 + (e / sigma)^2); the result is faded to uvst
 * (focal plane u_disparity) by 1 - confidence. A slab without depth draws uvst. */
function depthCode(p: Plan): string {
  const K = p.m.slabs.length;
  const dm = p.m.depth_model ?? { fixed_point_iters: 1, vis_sigma: 0.5 };
  if (!p.dep) throw new Error("mode depth: this light field has no depth channel");
  return `${p.dep.glsl()}
const int DB[${K}] = ${ints(p.depBase)};
const int DEPTH_ITERS = ${Math.trunc(dm.fixed_point_iters)};
const float VIS_SIGMA = ${dm.vis_sigma.toPrecision(9)};

// (disparity, confidence) of the depth sample nearest st position (x = col, y = row)
vec2 dep_at(int k, int iv, int iu, float x, float y) {
  int c = clamp(int(floor(x + 0.5)), 0, NS_[k] - 1);
  int r = clamp(int(floor(y + 0.5)), 0, NT_[k] - 1);
  return fetch_dep(DB[k] + ((iv * NU_[k] + iu) * NT_[k] + r) * NS_[k] + c).xy;
}

bool on_image(float x, float y, int ns, int nt) {
  return -0.5 <= x && x <= float(ns) - 0.5 && -0.5 <= y && y <= float(nt) - 0.5;
}

vec3 depth_sample(int k, float fu, float fv, float fc, float fr) {
  ivec4 d = DIMS[k];
  int nu = d.x;
  int nv = d.y;
  int ns = d.z;
  int nt = d.w;
  float sc = SIGMA[k].x;
  float sr = SIGMA[k].y;
  vec3 a = vec3(0.0);
  float conf = 0.0;
  if (DB[k] >= 0) {
    float u0 = floor(fu);
    float v0 = floor(fv);
    float wu = fu - u0;
    float wv = fv - v0;
    bool found = false;
    float D = 0.0;
    float D_any = 0.0;
    float conf_any = -1.0;
    for (int jv = 0; jv < 2; jv++) {
      int iv = clamp(int(v0) + jv, 0, nv - 1);
      float wy = jv == 1 ? wv : 1.0 - wv;
      for (int ju = 0; ju < 2; ju++) {
        int iu = clamp(int(u0) + ju, 0, nu - 1);
        if ((ju == 1 ? wu : 1.0 - wu) * wy == 0.0) continue;
        float ou = sc * (float(iu) - fu);
        float ov = sr * (float(iv) - fv);
        float Dj = dep_at(k, iv, iu, fc, fr).x;
        for (int it = 0; it < DEPTH_ITERS; it++) Dj = dep_at(k, iv, iu, fc + Dj * ou, fr + Dj * ov).x;
        float x = fc + Dj * ou;
        float y = fr + Dj * ov;
        if (!on_image(x, y, ns, nt)) continue;
        vec2 e = dep_at(k, iv, iu, x, y);
        if (e.y > conf_any) {
          D_any = Dj;
          conf_any = e.y;
        }
        if (abs(e.x - Dj) <= VIS_SIGMA && e.y >= 0.25 && (!found || Dj < D)) {
          D = Dj;
          conf = e.y;
          found = true;
        }
      }
    }
    if (!found) {
      // no neighbour settled on a trusted depth: its best guess, at its own confidence
      D = D_any;
      conf = max(conf_any, 0.0);
    }
    float w_sum = 0.0;
    vec3 c = vec3(0.0);
    for (int jv = 0; jv < 2; jv++) {
      int iv = clamp(int(v0) + jv, 0, nv - 1);
      float wy = jv == 1 ? wv : 1.0 - wv;
      for (int ju = 0; ju < 2; ju++) {
        int iu = clamp(int(u0) + ju, 0, nu - 1);
        float w = (ju == 1 ? wu : 1.0 - wu) * wy;
        if (w == 0.0) continue;
        float x = fc + D * sc * (float(iu) - fu);
        float y = fr + D * sr * (float(iv) - fv);
        if (!on_image(x, y, ns, nt)) continue; // the neighbour did not record that point
        float e = (dep_at(k, iv, iu, x, y).x - D) * (1.0 / VIS_SIGMA);
        w = w / (1.0 + e * e);
        float xf = floor(x);
        float yf = floor(y);
        uvec3 q = st_bilinear(view_ctx(k, iv, iu), clamp(int(yf), 0, nt - 1), clamp(int(yf) + 1, 0, nt - 1),
                              clamp(int(xf), 0, ns - 1), clamp(int(xf) + 1, 0, ns - 1), bweights(x - xf, y - yf));
        c += w * vec3(q);
        w_sum += w;
      }
    }
    if (w_sum <= 1e-6) conf = 0.0;
    else a = c * (conf / w_sum);
  }
  if (conf < 0.998) {
    float rest = 1.0 - conf;
    if (DEPTH_FOCUS_ST) {
      a += rest * vec3(uvst_int(k, fu, fv, fc, fr));
    } else {
      acc = vec3(0.0);
      wsum = 0.0;
      interp(k, fu, fv, fc, fr, u_disparity * sc, u_disparity * sr, rest);
      a += acc;
    }
  }
  return a;
}

vec3 depth_stored(int k, float fu, float fv, float fc, float fr) {
  return floor(clamp(depth_sample(k, fu, fv, fc, fr) + 0.5, 0.0, 255.0));
}`;
}

export function fragmentShader(p: Plan, v: Variant): string {
  const K = p.m.slabs.length;
  const dims = p.m.slabs.map((s) => `ivec4(${s.shape[1]}, ${s.shape[0]}, ${s.shape[3]}, ${s.shape[2]})`);
  // refocus shifts per uv step: the signs with the row scaled by the slab's sampling ratio
  const sig = p.m.slabs.map((s) => `vec2(${s.disparity_steps[0].toPrecision(9)}, ${s.disparity_steps[1].toPrecision(9)})`);
  return `#version 300 es
precision highp float;
precision highp int;
const int NSLAB = ${K};
const bool GRID = ${v.grid};
const int MODE = ${v.mode};
const bool FAST = ${v.mode !== 3 && v.fast && !v.grid && !v.partial};
const bool PARTIAL = ${v.partial && v.mode !== 3};
const bool DEPTH_FOCUS_ST = ${v.mode === 3 && v.fast};
const ivec4 DIMS[NSLAB] = ivec4[](${dims.join(", ")}); // NU, NV, NS, NT
const vec2 SIGMA[NSLAB] = vec2[](${sig.join(", ")});
uniform vec3 u_auv[NSLAB * 3];
uniform vec3 u_ast[NSLAB * 3];
uniform vec3 u_g[NSLAB];
uniform mat3x4 u_euv[NSLAB]; // the four edge lines, e . p per row
uniform mat3x4 u_est[NSLAB];
uniform float u_sign[NSLAB]; // sign of C . st plane
uniform int u_slab_of[NSLAB]; // slot -> slab
uniform int u_active; // slots in use (slabs not culled)
uniform vec2 u_origin; // the maps take (x, y) - u_origin
uniform float u_height;
uniform int u_slab;
uniform vec2 u_uv; // (fu, fv)
uniform float u_disparity;
uniform int u_aperture;
uniform vec3 u_bg;
out vec4 o_color;

${fetchCode(p)}

vec3 acc;
float wsum;

bool view_in(int k, int iv, int iu) { return !PARTIAL || captured(k, iv, iu); }

// _interp: add weight times the interpolated sample at (fu, fv, fc, fr)
void interp(int k, float fu, float fv, float fc, float fr, float dc, float dr, float weight) {
  ivec4 d = DIMS[k];
  int nu = d.x;
  int nv = d.y;
  int ns = d.z;
  int nt = d.w;
  if (MODE == 0) {
    int iu = clamp(int(floor(fu + 0.5)), 0, nu - 1);
    int iv = clamp(int(floor(fv + 0.5)), 0, nv - 1);
    if (!view_in(k, iv, iu)) return;
    int c = clamp(int(floor(fc + dc * (float(iu) - fu) + 0.5)), 0, ns - 1);
    int r = clamp(int(floor(fr + dr * (float(iv) - fv) + 0.5)), 0, nt - 1);
    acc += weight * vec3(tap(view_ctx(k, iv, iu), r, c));
    wsum += weight;
    return;
  }
  float u0 = floor(fu);
  float v0 = floor(fv);
  float wu = fu - u0;
  float wv = fv - v0;
  for (int jv = 0; jv < 2; jv++) {
    int iv_raw = int(v0) + jv;
    int iv = clamp(iv_raw, 0, nv - 1);
    float wy = jv == 1 ? wv : 1.0 - wv;
    for (int ju = 0; ju < 2; ju++) {
      int iu_raw = int(u0) + ju;
      int iu = clamp(iu_raw, 0, nu - 1);
      float wx = ju == 1 ? wu : 1.0 - wu;
      float w_uv = weight * wx * wy;
      if (w_uv == 0.0 || !view_in(k, iv, iu)) continue;
      wsum += w_uv;
      float sc = fc + dc * (float(iu_raw) - fu);
      float sr = fr + dr * (float(iv_raw) - fv);
      Ctx cx = view_ctx(k, iv, iu);
      if (MODE == 1) {
        int c = clamp(int(floor(sc + 0.5)), 0, ns - 1);
        int r = clamp(int(floor(sr + 0.5)), 0, nt - 1);
        acc += w_uv * vec3(tap(cx, r, c));
      } else {
        float c0f = floor(sc);
        float r0f = floor(sr);
        float ws = sc - c0f;
        float wt = sr - r0f;
        int c0 = clamp(int(c0f), 0, ns - 1);
        int c1 = clamp(int(c0f) + 1, 0, ns - 1);
        int r0 = clamp(int(r0f), 0, nt - 1);
        int r1 = clamp(int(r0f) + 1, 0, nt - 1);
        acc += w_uv * (1.0 - ws) * (1.0 - wt) * vec3(tap(cx, r0, c0));
        acc += w_uv * ws * (1.0 - wt) * vec3(tap(cx, r0, c1));
        acc += w_uv * (1.0 - ws) * wt * vec3(tap(cx, r1, c0));
        acc += w_uv * ws * wt * vec3(tap(cx, r1, c1));
      }
    }
  }
}

// _sample: the synthetic aperture averages N x N lookups one uv step apart, dropping those
// off the grid
void sample_at(int k, float fu, float fv, float fc, float fr) {
  ivec4 d = DIMS[k];
  float nu = float(d.x);
  float nv = float(d.y);
  float dc = u_disparity * SIGMA[k].x;
  float dr = u_disparity * SIGMA[k].y;
  acc = vec3(0.0);
  wsum = 0.0;
  if (u_aperture <= 1) {
    interp(k, fu, fv, fc, fr, dc, dr, 1.0);
    return;
  }
  float half_ = 0.5 * float(u_aperture - 1);
  int count = 0;
  for (int a = 0; a < u_aperture; a++) {
    float gv = fv + (float(a) - half_);
    if (gv < -0.5 || gv > nv - 0.5) continue;
    for (int b = 0; b < u_aperture; b++) {
      float gu = fu + (float(b) - half_);
      if (gu < -0.5 || gu > nu - 0.5) continue;
      count++;
    }
  }
  if (count == 0) {
    interp(k, fu, fv, fc, fr, dc, dr, 1.0);
    return;
  }
  float w = 1.0 / float(count);
  for (int a = 0; a < u_aperture; a++) {
    float ov = float(a) - half_;
    float gv = fv + ov;
    if (gv < -0.5 || gv > nv - 0.5) continue;
    for (int b = 0; b < u_aperture; b++) {
      float ou = float(b) - half_;
      float gu = fu + ou;
      if (gu < -0.5 || gu > nu - 0.5) continue;
      interp(k, gu, gv, fc + dc * ou, fr + dr * ov, dc, dr, w);
    }
  }
}

// _bilinear_weights / _blend4: 8-bit weights summing to 256, rounded integer blends
ivec4 bweights(float fa, float fb) {
  int wa = int(fa * 256.0 + 0.5);
  int wb = int(fb * 256.0 + 0.5);
  int w11 = (wa * wb + 128) >> 8;
  return ivec4(256 - wa - wb + w11, wa - w11, wb - w11, w11);
}
uvec3 blend4(uvec3 p0, uvec3 p1, uvec3 p2, uvec3 p3, ivec4 w) {
  uvec4 u = uvec4(w);
  return (p0 * u.x + p1 * u.y + p2 * u.z + p3 * u.w + 128u) >> 8;
}
uvec3 st_bilinear(Ctx cx, int r0, int r1, int c0, int c1, ivec4 w) {
  return blend4(tap(cx, r0, c0), tap(cx, r0, c1), tap(cx, r1, c0), tap(cx, r1, c1), w);
}

// _uvst_fast: quadrilinear, focal plane on st, integer blends
uvec3 uvst_int(int k, float fu, float fv, float fc, float fr) {
  ivec4 d = DIMS[k];
  float u0f = floor(fu);
  float v0f = floor(fv);
  int iu0 = clamp(int(u0f), 0, d.x - 1);
  int iu1 = clamp(int(u0f) + 1, 0, d.x - 1);
  int iv0 = clamp(int(v0f), 0, d.y - 1);
  int iv1 = clamp(int(v0f) + 1, 0, d.y - 1);
  float c0f = floor(fc);
  float r0f = floor(fr);
  int c0 = clamp(int(c0f), 0, d.z - 1);
  int c1 = clamp(int(c0f) + 1, 0, d.z - 1);
  int r0 = clamp(int(r0f), 0, d.w - 1);
  int r1 = clamp(int(r0f) + 1, 0, d.w - 1);
  ivec4 wst = bweights(fc - c0f, fr - r0f);
  return blend4(st_bilinear(view_ctx(k, iv0, iu0), r0, r1, c0, c1, wst), st_bilinear(view_ctx(k, iv0, iu1), r0, r1, c0, c1, wst),
                st_bilinear(view_ctx(k, iv1, iu0), r0, r1, c0, c1, wst), st_bilinear(view_ctx(k, iv1, iu1), r0, r1, c0, c1, wst),
                bweights(fu - u0f, fv - v0f));
}

// the camera kernel's fast paths (pinhole aperture, focal plane on st)
uvec3 fast_sample(int k, float fu, float fv, float fc, float fr) {
  ivec4 d = DIMS[k];
  int nu = d.x;
  int nv = d.y;
  int ns = d.z;
  int nt = d.w;
  if (MODE == 0) {
    int iu = clamp(int(floor(fu + 0.5)), 0, nu - 1);
    int iv = clamp(int(floor(fv + 0.5)), 0, nv - 1);
    return tap(view_ctx(k, iv, iu), clamp(int(floor(fr + 0.5)), 0, nt - 1), clamp(int(floor(fc + 0.5)), 0, ns - 1));
  }
  float u0f = floor(fu);
  float v0f = floor(fv);
  int iu0 = clamp(int(u0f), 0, nu - 1);
  int iu1 = clamp(int(u0f) + 1, 0, nu - 1);
  int iv0 = clamp(int(v0f), 0, nv - 1);
  int iv1 = clamp(int(v0f) + 1, 0, nv - 1);
  if (MODE == 1) {
    ivec4 wuv = bweights(fu - u0f, fv - v0f);
    int c = clamp(int(floor(fc + 0.5)), 0, ns - 1);
    int r = clamp(int(floor(fr + 0.5)), 0, nt - 1);
    return blend4(tap(view_ctx(k, iv0, iu0), r, c), tap(view_ctx(k, iv0, iu1), r, c),
                  tap(view_ctx(k, iv1, iu0), r, c), tap(view_ctx(k, iv1, iu1), r, c), wuv);
  }
  return uvst_int(k, fu, fv, fc, fr);
}
${v.mode === 3 ? depthCode(p) : "vec3 depth_stored(int k, float fu, float fv, float fc, float fr) { return vec3(0.0); } // not this variant's"}

vec3 stored(int k, float fu, float fv, float fc, float fr) {
  sample_at(k, fu, fv, fc, fr);
  if (PARTIAL) {
    if (wsum <= 0.0) return u_bg;
    acc /= wsum;
  }
  return floor(clamp(acc + 0.5, 0.0, 255.0));
}

void main() {
  float x = gl_FragCoord.x - 0.5;
  float y = u_height - gl_FragCoord.y - 0.5;
  vec3 rgb;
  if (GRID) {
    rgb = MODE == 3 ? depth_stored(u_slab, u_uv.x, u_uv.y, x, y) : stored(u_slab, u_uv.x, u_uv.y, x, y);
  } else {
    vec3 p = vec3(x - u_origin.x, y - u_origin.y, 1.0);
    int owner = -1;
    float best = 0.0;
    float hu_o = 1.0;
    float hs_o = 1.0;
    // the camera's non-culled slabs, packed into the first u_active slots
    for (int i = 0; i < NSLAB; i++) {
      if (i >= u_active) break;
      float hu = dot(u_auv[3 * i + 2], p);
      float hs = dot(u_ast[3 * i + 2], p);
      // the ray meets the st plane in front of the camera, is oriented from uv to st
      if (hu == 0.0 || hs == 0.0 || sign(hs) != -u_sign[i]) continue;
      if (sign(hu) * sign(hs) * dot(u_g[i], p) < 0.0) continue;
      // smallest edge margin over both quadrilaterals, texture units (kernel's _margin):
      // min over edges of e.p / h is (min or max of e.p) / h, by the sign of h
      vec4 du = u_euv[i] * p;
      vec4 ds = u_est[i] * p;
      float mu = (hu > 0.0 ? min(min(du.x, du.y), min(du.z, du.w)) : max(max(du.x, du.y), max(du.z, du.w))) / hu;
      float ms = (hs > 0.0 ? min(min(ds.x, ds.y), min(ds.z, ds.w)) : max(max(ds.x, ds.y), max(ds.z, ds.w))) / hs;
      float m = min(mu, ms);
      if (m < -1e-9) continue;
      if (owner < 0 || m > best) {
        owner = i;
        best = m;
        hu_o = hu;
        hs_o = hs;
      }
    }
    if (owner < 0) {
      rgb = u_bg;
    } else {
      int i = owner;
      int k = u_slab_of[i];
      float fu = dot(u_auv[3 * i], p) / hu_o;
      float fv = dot(u_auv[3 * i + 1], p) / hu_o;
      float fc = dot(u_ast[3 * i], p) / hs_o;
      float fr = dot(u_ast[3 * i + 1], p) / hs_o;
      if (MODE == 3) {
        rgb = depth_stored(k, fu, fv, fc, fr);
      } else if (FAST) {
        rgb = vec3(fast_sample(k, fu, fv, fc, fr));
      } else {
        rgb = stored(k, fu, fv, fc, fr);
      }
    }
  }
  o_color = vec4(rgb / 255.0, 1.0);
}
`;
}

export const VERTEX_SHADER = `#version 300 es
// one triangle covering the viewport
void main() {
  vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
`;

export const LINE_VS = `#version 300 es
in vec4 a_pos;
void main() { gl_Position = a_pos; }
`;

export const LINE_FS = `#version 300 es
precision mediump float;
uniform vec4 u_color;
out vec4 o_color;
void main() { o_color = u_color; }
`;
