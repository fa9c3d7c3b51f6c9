// WebGL2 drawing: the light-field program (one full-viewport triangle, everything per pixel
// in the fragment shader), the slab-outline overlay, and reading the canvas back.

import { clipOf, slabParams } from "./geometry";
import type { Plan } from "./plan";
import { fragmentShader, LINE_FS, LINE_VS, variantKey, VERTEX_SHADER, type Variant } from "./shader";
import type { Camera, Mode } from "./types";

export class ShaderError extends Error {}

function compile(gl: WebGL2RenderingContext, vs: string, fs: string, what: string): WebGLProgram {
  const prog = gl.createProgram();
  if (!prog) throw new ShaderError(`${what}: createProgram failed`);
  for (const [type, src] of [
    [gl.VERTEX_SHADER, vs],
    [gl.FRAGMENT_SHADER, fs],
  ] as const) {
    const sh = gl.createShader(type);
    if (!sh) throw new ShaderError(`${what}: createShader failed`);
    gl.shaderSource(sh, src);
    gl.compileShader(sh);
    if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS) && !gl.isContextLost()) {
      const log = gl.getShaderInfoLog(sh) ?? "";
      throw new ShaderError(`${what}: shader compile failed: ${log.trim().split("\n").slice(0, 4).join(" | ")}`);
    }
    gl.attachShader(prog, sh);
    gl.deleteShader(sh);
  }
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS) && !gl.isContextLost()) {
    throw new ShaderError(`${what}: program link failed: ${(gl.getProgramInfoLog(prog) ?? "").trim()}`);
  }
  return prog;
}

export interface DrawState {
  mode: Mode;
  disparity: number;
  aperture: number;
  partial: boolean;
  outline: boolean;
  /** a pinhole camera, or the view from uv position (fu, fv) of one slab on its st grid */
  view: { kind: "camera"; cam: Camera } | { kind: "grid"; slab: number; fu: number; fv: number };
}

const MODE_ID: Record<Mode, number> = { nearest: 0, uv: 1, uvst: 2, depth: 3 };

interface Program {
  prog: WebGLProgram;
  loc: Map<string, WebGLUniformLocation | null>;
}

export class Renderer {
  private readonly programs = new Map<string, Program>();
  private readonly lineProg: WebGLProgram;
  private readonly lineBuf: WebGLBuffer;
  private readonly lineVao: WebGLVertexArrayObject;
  private readonly vao: WebGLVertexArrayObject;
  private cur: Program | null = null;

  constructor(
    private readonly gl: WebGL2RenderingContext,
    private readonly plan: Plan,
  ) {
    this.lineProg = compile(gl, LINE_VS, LINE_FS, "outline shader");
    const vao = gl.createVertexArray();
    const lvao = gl.createVertexArray();
    const buf = gl.createBuffer();
    if (!vao || !lvao || !buf) throw new ShaderError("cannot create vertex arrays");
    this.vao = vao;
    this.lineVao = lvao;
    this.lineBuf = buf;
    gl.bindVertexArray(lvao);
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    const aPos = gl.getAttribLocation(this.lineProg, "a_pos");
    gl.enableVertexAttribArray(aPos);
    gl.vertexAttribPointer(aPos, 4, gl.FLOAT, false, 0, 0);
    gl.bindVertexArray(null);
    // texture units: one per array, in store order (also for a store not loaded yet)
    let unit = 0;
    for (const s of plan.stores) s.units = [...Array(s.nArrays).keys()].map(() => unit++);
  }

  /** The program of a variant, compiled on first use. */
  private program(v: Variant): Program {
    const key = variantKey(v);
    let p = this.programs.get(key);
    if (!p) {
      const gl = this.gl;
      const prog = compile(gl, VERTEX_SHADER, fragmentShader(this.plan, v), "light-field shader");
      gl.useProgram(prog);
      for (const s of this.plan.stores) {
        s.units.forEach((unit, a) => gl.uniform1i(gl.getUniformLocation(prog, `s_${s.name}${a}`), unit));
      }
      p = { prog, loc: new Map() };
      this.programs.set(key, p);
    }
    return p;
  }

  private u(name: string): WebGLUniformLocation | null {
    const p = this.cur!;
    if (!p.loc.has(name)) p.loc.set(name, this.gl.getUniformLocation(p.prog, name));
    return p.loc.get(name) ?? null;
  }

  /** The fragment shader source of a variant (for inspection). */
  shaderSource(v: Variant): string {
    return fragmentShader(this.plan, v);
  }

  draw(st: DrawState): void {
    const gl = this.gl;
    const { m } = this.plan;
    const W = gl.drawingBufferWidth;
    const H = gl.drawingBufferHeight;
    gl.viewport(0, 0, W, H);
    const grid = st.view.kind === "grid";
    const depth = st.mode === "depth";
    if (depth && !this.plan.depthLoaded) throw new Error("mode depth: the depth is not loaded yet");
    // mode depth is a pinhole view (aperture ignored); its fall-back is integer when focused on st
    const fast = depth ? st.disparity === 0 : !grid && st.aperture <= 1 && st.disparity === 0 && !st.partial;
    this.cur = this.program({ grid, mode: MODE_ID[st.mode], fast, partial: st.partial });
    gl.useProgram(this.cur.prog);
    for (const s of this.plan.stores) {
      s.textures.forEach((t, a) => {
        gl.activeTexture(gl.TEXTURE0 + s.units[a]!);
        gl.bindTexture(gl.TEXTURE_2D_ARRAY, t);
      });
    }
    gl.activeTexture(gl.TEXTURE0);
    const K = m.slabs.length;
    const f = (n: number): Float32Array => new Float32Array(n);
    const auv = f(9 * K);
    const ast = f(9 * K);
    const g = f(3 * K);
    const euv = f(12 * K);
    const est = f(12 * K);
    const sign = f(K);
    const slabOf = new Int32Array(K);
    let active = 0;
    let ox = 0;
    let oy = 0;
    // column-major mat3x4: column j holds coefficient j of the four edge lines
    const edges = (e: number[], out: Float32Array, at: number): void => {
      for (let j = 0; j < 3; j++) for (let r = 0; r < 4; r++) out[at + 4 * j + r] = e[3 * r + j]!;
    };
    if (st.view.kind === "camera") {
      const cam = st.view.cam;
      // an integer origin near the image centre: exact in float32, small |p| in the maps
      ox = Math.round((cam.width - 1) / 2);
      oy = Math.round((cam.height - 1) / 2);
      m.slabs.forEach((slab, k) => {
        const P = slabParams(cam, slab, ox, oy);
        if (P.culled) return; // back-facing: not even tested per pixel
        const i = active++;
        auv.set(P.auv, 9 * i);
        ast.set(P.ast, 9 * i);
        g.set(P.g, 3 * i);
        edges(P.euv, euv, 12 * i);
        edges(P.est, est, 12 * i);
        sign[i] = P.aSign;
        slabOf[i] = k;
      });
    } else {
      gl.uniform1i(this.u("u_slab"), st.view.slab);
      gl.uniform2f(this.u("u_uv"), st.view.fu, st.view.fv);
    }
    gl.uniform3fv(this.u("u_auv"), auv);
    gl.uniform3fv(this.u("u_ast"), ast);
    gl.uniform3fv(this.u("u_g"), g);
    gl.uniformMatrix3x4fv(this.u("u_euv"), false, euv);
    gl.uniformMatrix3x4fv(this.u("u_est"), false, est);
    gl.uniform1fv(this.u("u_sign"), sign);
    gl.uniform1iv(this.u("u_slab_of"), slabOf);
    gl.uniform1i(this.u("u_active"), active);
    gl.uniform2f(this.u("u_origin"), ox, oy);
    gl.uniform1f(this.u("u_height"), H);
    gl.uniform1f(this.u("u_disparity"), st.disparity);
    gl.uniform1i(this.u("u_aperture"), Math.max(1, Math.round(st.aperture)));
    const bg = m.background_rgb ?? [0, 0, 0];
    gl.uniform3f(this.u("u_bg"), bg[0], bg[1], bg[2]);
    gl.bindVertexArray(this.vao);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    if (st.outline && st.view.kind === "camera") this.drawOutline(st.view.cam);
    gl.bindVertexArray(null);
  }

  /** The uv (orange) and st (cyan) quads' edges as lines. */
  private drawOutline(cam: Camera): void {
    const gl = this.gl;
    const uvPts: number[] = [];
    const stPts: number[] = [];
    for (const s of this.plan.m.slabs) {
      for (const [q, out] of [
        [s.uv, uvPts],
        [s.st, stPts],
      ] as const) {
        for (let i = 0; i < 4; i++) {
          out.push(...clipOf(cam, q.corners_xyzw[i]!), ...clipOf(cam, q.corners_xyzw[(i + 1) % 4]!));
        }
      }
    }
    gl.useProgram(this.lineProg);
    gl.bindVertexArray(this.lineVao);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.lineBuf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([...uvPts, ...stPts]), gl.DYNAMIC_DRAW);
    const col = gl.getUniformLocation(this.lineProg, "u_color");
    gl.uniform4f(col, 1.0, 0.6, 0.1, 1.0);
    gl.drawArrays(gl.LINES, 0, uvPts.length / 4);
    gl.uniform4f(col, 0.2, 0.9, 1.0, 1.0);
    gl.drawArrays(gl.LINES, uvPts.length / 4, stPts.length / 4);
  }

  /** RGBA of the canvas, top row first (readPixels is bottom row first: flip). */
  pixels(): Uint8Array {
    const gl = this.gl;
    const W = gl.drawingBufferWidth;
    const H = gl.drawingBufferHeight;
    const buf = new Uint8Array(W * H * 4);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, buf);
    const out = new Uint8Array(W * H * 4);
    const row = W * 4;
    for (let y = 0; y < H; y++) out.set(buf.subarray((H - 1 - y) * row, (H - y) * row), y * row);
    return out;
  }
}
