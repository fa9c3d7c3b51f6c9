// Talking to the viewer API (docs/viewer-api.md): every failure becomes an ApiError whose
// message is the server's one-line `error` (or says what went wrong on the way).

import type { Manifest } from "./types";

export class ApiError extends Error {}

export class Api {
  constructor(readonly base: string) {}

  private url(path: string): string {
    return new URL(path, new URL(this.base, window.location.href)).toString();
  }

  private async get(path: string): Promise<Response> {
    let r: Response;
    try {
      r = await fetch(this.url(path), { cache: "no-store" });
    } catch (e) {
      throw new ApiError(`cannot reach the viewer API at ${this.url(path)}: ${String(e)}`);
    }
    if (!r.ok) {
      let msg = `${this.url(path)}: HTTP ${r.status} ${r.statusText}`;
      try {
        const body = (await r.json()) as { error?: unknown };
        if (typeof body.error === "string") msg = `${body.error} (HTTP ${r.status})`;
      } catch {
        // not the API's JSON error: keep the URL and status line
      }
      throw new ApiError(msg);
    }
    return r;
  }

  async manifest(): Promise<Manifest> {
    const r = await this.get("lightfield.json");
    let m: Manifest;
    try {
      m = (await r.json()) as Manifest;
    } catch {
      throw new ApiError("lightfield.json: the manifest is not valid JSON");
    }
    if (m.format !== "lightslab-web") throw new ApiError(`lightfield.json: unknown format ${JSON.stringify(m.format)}`);
    if (m.version !== 1) throw new ApiError(`lightfield.json: manifest version ${m.version} is not supported (this page reads version 1)`);
    if (!Array.isArray(m.slabs) || m.slabs.length === 0) throw new ApiError("lightfield.json: no slabs");
    return m;
  }

  /** A binary body, checked against the size the manifest implies. */
  async bytes(path: string, expected: number): Promise<ArrayBuffer> {
    const b = await (await this.get(path)).arrayBuffer();
    if (b.byteLength !== expected) {
      throw new ApiError(`${path}: ${b.byteLength} bytes, expected ${expected} from the manifest`);
    }
    return b;
  }
}
