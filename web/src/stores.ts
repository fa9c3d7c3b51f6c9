// Texture stores: how arrays of samples, codebooks and indices are laid out in
// TEXTURE_2D_ARRAYs within the context's limits, how they are uploaded (also in parts, for
// views that arrive while a scan runs) and the GLSL that reads them with texelFetch.
//
// Two layouts:
// * image stores (st images of raw views, reference views): an atlas of equal cells per
//   layer, layers in arrays, several arrays when one has too few layers; when one cell does
//   not fit the texture size, the images are stored linearly instead;
// * linear stores (codebooks, indices, tables): element i at texel (i % W, (i / W) % H) of
//   layer i / (W H), W and H powers of two.

export interface Limits {
  maxTexture: number;
  maxLayers: number;
  maxUnits: number;
}

export type Texel = "u8x3" | "i16x3" | "u16" | "i32" | "u8" | "f32x2";

interface Fmt {
  internal: number;
  format: number;
  type: number;
  channels: number;
  bytes: number;
  sampler: string;
}

function fmt(gl: WebGL2RenderingContext, t: Texel): Fmt {
  switch (t) {
    case "u8x3":
      return { internal: gl.RGB8UI, format: gl.RGB_INTEGER, type: gl.UNSIGNED_BYTE, channels: 3, bytes: 3, sampler: "usampler2DArray" };
    case "i16x3":
      return { internal: gl.RGB16I, format: gl.RGB_INTEGER, type: gl.SHORT, channels: 3, bytes: 6, sampler: "isampler2DArray" };
    case "u16":
      return { internal: gl.R16UI, format: gl.RED_INTEGER, type: gl.UNSIGNED_SHORT, channels: 1, bytes: 2, sampler: "usampler2DArray" };
    case "i32":
      return { internal: gl.R32I, format: gl.RED_INTEGER, type: gl.INT, channels: 1, bytes: 4, sampler: "isampler2DArray" };
    case "u8":
      return { internal: gl.R8UI, format: gl.RED_INTEGER, type: gl.UNSIGNED_BYTE, channels: 1, bytes: 1, sampler: "usampler2DArray" };
    case "f32x2": // read with texelFetch only: no filtering, no float-texture extension needed
      return { internal: gl.RG32F, format: gl.RG, type: gl.FLOAT, channels: 2, bytes: 8, sampler: "sampler2DArray" };
  }
}

export class LimitError extends Error {}

const floorPow2 = (n: number): number => 2 ** Math.floor(Math.log2(Math.max(1, n)));
const ceilPow2 = (n: number): number => 2 ** Math.ceil(Math.log2(Math.max(1, n)));

/** One store: its geometry, its textures (one per array) and the GLSL fetch function. */
export class Store {
  readonly textures: WebGLTexture[] = [];
  readonly f: Fmt;
  // linear: W, H (powers of two); atlas: cell (cw, ch), ax cells across, ay down
  W = 0;
  H = 0;
  ax = 0;
  ay = 0;
  cw = 0;
  ch = 0;
  perLayer = 0; // atlas: images per layer
  layersPerArray = 0;
  nLayers = 0;
  units: number[] = []; // texture unit of each array (set by the renderer)

  constructor(
    private readonly gl: WebGL2RenderingContext,
    readonly name: string,
    readonly texel: Texel,
    readonly count: number, // linear: elements; atlas: images
    lim: Limits,
    image?: { nt: number; ns: number; elements: number },
  ) {
    this.f = fmt(gl, texel);
    const mt = lim.maxTexture;
    if (image && image.ns <= mt && image.nt <= mt) {
      this.cw = image.ns;
      this.ch = image.nt;
      this.ax = Math.min(Math.floor(mt / image.ns), Math.max(1, count));
      this.ay = Math.min(Math.floor(mt / image.nt), Math.ceil(Math.max(1, count) / this.ax));
      this.perLayer = this.ax * this.ay;
      this.nLayers = Math.ceil(Math.max(1, count) / this.perLayer);
      this.W = this.ax * this.cw;
      this.H = this.ay * this.ch;
    } else {
      const n = Math.max(1, image ? image.elements : count);
      const p = floorPow2(mt);
      this.W = Math.min(p, ceilPow2(n));
      this.H = Math.min(p, ceilPow2(Math.ceil(n / this.W)));
      this.nLayers = Math.ceil(n / (this.W * this.H));
    }
    this.layersPerArray = Math.min(this.nLayers, lim.maxLayers);
    if (this.layersPerArray < 1) throw new LimitError(`${name}: no texture layers allowed`);
  }

  get atlas(): boolean {
    return this.perLayer > 0;
  }

  get nArrays(): number {
    return Math.ceil(this.nLayers / this.layersPerArray);
  }

  get bytes(): number {
    return this.nLayers * this.W * this.H * this.f.bytes;
  }

  /** Allocate the textures (after the unit budget was checked). */
  allocate(): void {
    const gl = this.gl;
    for (let a = 0; a < this.nArrays; a++) {
      const t = gl.createTexture();
      if (!t) throw new Error("createTexture failed");
      gl.bindTexture(gl.TEXTURE_2D_ARRAY, t);
      const layers = Math.min(this.layersPerArray, this.nLayers - a * this.layersPerArray);
      gl.texStorage3D(gl.TEXTURE_2D_ARRAY, 1, this.f.internal, this.W, this.H, layers);
      // integer textures are only complete with NEAREST filtering
      gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
      gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
      this.textures.push(t);
    }
  }

  private sub(layer: number, x: number, y: number, w: number, h: number, data: ArrayBufferView): void {
    const gl = this.gl;
    const a = Math.floor(layer / this.layersPerArray);
    gl.bindTexture(gl.TEXTURE_2D_ARRAY, this.textures[a]!);
    gl.texSubImage3D(gl.TEXTURE_2D_ARRAY, 0, x, y, layer - a * this.layersPerArray, w, h, 1, this.f.format, this.f.type, data);
  }

  /** Upload elements [start, start + n) of a linear store (n = data.length / channels). */
  uploadLinear(start: number, data: Uint8Array | Int16Array | Uint16Array | Int32Array | Float32Array): void {
    const c = this.f.channels;
    const n = data.length / c;
    let i = 0;
    while (i < n) {
      const e = start + i;
      const layer = Math.floor(e / (this.W * this.H));
      const inLayer = e - layer * this.W * this.H;
      const y = Math.floor(inLayer / this.W);
      const x = inLayer - y * this.W;
      if (x !== 0 || n - i < this.W) {
        const w = Math.min(this.W - x, n - i);
        this.sub(layer, x, y, w, 1, data.subarray(i * c, (i + w) * c));
        i += w;
      } else {
        const h = Math.min(this.H - y, Math.floor((n - i) / this.W));
        this.sub(layer, 0, y, this.W, h, data.subarray(i * c, (i + h * this.W) * c));
        i += h * this.W;
      }
    }
  }

  /** Upload image `index` (nt x ns x 3 bytes) of an image store; `elem` is its first
   * element in the linear layout (images of different slabs may differ in size). */
  uploadImage(index: number, elem: number, data: Uint8Array, nt: number, ns: number): void {
    if (!this.atlas) {
      this.uploadLinear(elem, data);
      return;
    }
    const layer = Math.floor(index / this.perLayer);
    const slot = index - layer * this.perLayer;
    this.sub(layer, (slot % this.ax) * this.cw, Math.floor(slot / this.ax) * this.ch, ns, nt, data);
  }

  /** Sampler declarations and the GLSL fetch: `<ret> fetch_<name>(int i)` for linear stores,
   * `<ret> fetch_<name>(int image, int row, int col)` for atlas stores. */
  glsl(): string {
    const s = this.f.sampler;
    // one sampler per array, also before the textures are allocated (stores loaded on demand)
    const arrays = [...Array(this.nArrays).keys()];
    const decl = arrays.map((a) => `uniform highp ${s} s_${this.name}${a};`).join("\n");
    const ret = s.startsWith("u") ? "uvec4" : s.startsWith("i") ? "ivec4" : "vec4";
    const pick = (coord: string): string => {
      if (this.nArrays === 1) return `  return texelFetch(s_${this.name}0, ${coord}, 0);`;
      const lines = arrays.map((a) => `  if (arr == ${a}) return texelFetch(s_${this.name}${a}, ${coord}, 0);`);
      return `${lines.join("\n")}\n  return ${ret}(0);`;
    };
    const lpa = this.layersPerArray;
    if (this.atlas) {
      return `${decl}
${ret} fetch_${this.name}(int img, int row, int col) {
  int layer = img / ${this.perLayer};
  int slot = img - layer * ${this.perLayer};
  int arr = layer / ${lpa};
  ivec3 p = ivec3((slot % ${this.ax}) * ${this.cw} + col, (slot / ${this.ax}) * ${this.ch} + row, layer - arr * ${lpa});
${pick("p")}
}`;
    }
    const lw = Math.log2(this.W);
    const lh = Math.log2(this.H);
    return `${decl}
${ret} fetch_${this.name}(int i) {
  int layer = i >> ${lw + lh};
  int arr = layer / ${lpa};
  ivec3 p = ivec3(i & ${this.W - 1}, (i >> ${lw}) & ${this.H - 1}, layer - arr * ${lpa});
${pick("p")}
}`;
  }

  info(): Record<string, number | string | boolean> {
    return {
      name: this.name,
      texel: this.texel,
      atlas: this.atlas,
      width: this.W,
      height: this.H,
      layers: this.nLayers,
      arrays: this.nArrays,
      bytes: this.bytes,
      ...(this.atlas ? { images_per_layer: this.perLayer } : {}),
    };
  }

  dispose(): void {
    for (const t of this.textures) this.gl.deleteTexture(t);
    this.textures.length = 0;
  }
}
