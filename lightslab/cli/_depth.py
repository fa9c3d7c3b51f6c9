"""``lightslab depth`` (per-sample disparity into a store) and ``lightslab mipmap`` (the 4D
prefiltered pyramid, stored alongside)."""

from __future__ import annotations

import inspect
import shutil
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console

from ._errors import user_errors
from ._usage import CliUsageError, check_output, staged_output

console = Console(stderr=True, soft_wrap=True)  # one line per message, never wrapped


def parse_knobs(knobs: list[str], fn: Any) -> dict[str, Any]:
    """``KEY=VALUE`` strings -> keyword arguments of ``fn`` (its keyword-only parameters,
    ``progress`` excepted). Values: ``true``/``false``, an int, a float, ``A,B`` (a pair of
    floats), else the string. Unknown keys raise :class:`CliUsageError` listing the known
    ones."""
    params = inspect.signature(fn).parameters
    known = [n for n, p in params.items() if p.kind is p.KEYWORD_ONLY and n != "progress"]
    out: dict[str, Any] = {}
    for item in knobs:
        key, sep, text = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise CliUsageError(f"--knob {item!r}: expected KEY=VALUE (knobs: {', '.join(known)})")
        if key not in known:
            raise CliUsageError(f"--knob {key}: unknown (knobs: {', '.join(known)})")
        out[key] = _parse_value(text.strip())
    return out


def _parse_value(text: str) -> Any:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    if "," in text:
        try:
            return tuple(float(p) for p in text.split(","))
        except ValueError:
            pass
    return text


def register(app: typer.Typer) -> None:
    app.command("depth")(depth_cmd)
    app.command("mipmap")(mipmap_cmd)


def depth_cmd(
    lf_path: Annotated[Path, typer.Argument(
        metavar="LF", help="Light field store (a .lfz file, a .lid or a Stanford folder needs "
        "--out).")],
    out: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Store to write: a copy of LF with depth (default: LF in place).")]
    = None,
    slab: Annotated[list[int] | None, typer.Option(
        "--slab", min=0, help="Slab to estimate (repeatable; default: every slab).")] = None,
    knob: Annotated[list[str] | None, typer.Option(
        "--knob", metavar="KEY=VALUE", help="Estimator setting (repeatable): n_steps, "
        "d_range (LO,HI st px per uv step), radius, aggregation (guided, box, none), ...")]
    = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing --out.")]
    = False,
) -> None:
    """Estimate per-sample disparity (plane sweep, guided-filter aggregation, visibility,
    sub-step refinement) and store it as the light field's depth channel, for
    `lightslab render --mode depth`.

    A .lfz is read in place and its decoded samples are estimated from; --out is then a
    store (the decoded samples, written view row by view row, plus the depth), which
    `lightslab compress` turns back into a .lfz carrying depth.

    Every slab is estimated before anything is written, and each slab's depth is written
    under a temporary name and renamed into place (a --out copy likewise), so Ctrl-C never
    leaves a half-written depth channel.

    Example:
    lightslab depth scan.lf --knob n_steps=49
    """
    with user_errors():
        from lightslab.lightfield import MANIFEST_NAME, LightField, LightFieldStore, VQSource, save_lightfield
        from lightslab.viewer import estimate_depth

        from ._open import is_lfz, lfz_note, open_any, streaming_field

        kwargs = parse_knobs(knob or [], estimate_depth)
        is_store = lf_path.is_dir() and (lf_path / MANIFEST_NAME).is_file()
        lfz = is_lfz(lf_path)
        if not is_store and out is None:
            what = "a .lfz file holds no depth written in place" if lfz else "not a light field store"
            raise CliUsageError(f"{lf_path}: {what}; give --out STORE to write a store with depth")
        if out is not None:
            if out.resolve() == lf_path.resolve():
                raise CliUsageError(f"--out {out} is LF itself; leave --out out to write in place")
            if out.suffix.lower() == ".lfz":
                raise CliUsageError(f"--out {out}: depth is written into a store folder; "
                                    "`lightslab compress STORE` makes a .lfz with depth of it")
            check_output(out, folder=True, overwrite=overwrite)
        lf: LightField | VQSource
        if is_store:  # its old depth (perhaps corrupt) is not read: it is being replaced
            lf = LightFieldStore.open(lf_path, mode="r").to_lightfield(depth=False)
        else:
            lf = open_any(lf_path, progress=True)
            if isinstance(lf, VQSource):
                console.print(lfz_note(lf_path, lf))
        slabs = list(range(len(lf.slabs))) if not slab else list(dict.fromkeys(slab))
        for k in slabs:
            if not 0 <= k < len(lf.slabs):
                raise CliUsageError(f"--slab {k}: {lf_path} has slabs 0..{len(lf.slabs) - 1}")
        depths = {}
        for k in slabs:  # everything is computed before anything is written
            t0 = time.perf_counter()
            d = estimate_depth(lf, k, progress=True, **kwargs)
            dt = time.perf_counter() - t0
            depths[k] = d
            conf = float(np.mean(d.confidence >= 0.5))
            lo, hi = np.nanpercentile(d.disparity, [5, 95]) if d.disparity.size else (0, 0)
            console.print(f"slab {k}: disparity {lo:.2f} .. {hi:.2f} st px per uv step "
                          f"(5-95 %), {100 * conf:.0f} % confident, {dt:.1f} s")
        if out is None:
            target = lf_path
            with LightFieldStore.open(lf_path) as store:
                for k, d in depths.items():
                    store.write_depth(k, d)
        else:
            # a copy under a temporary name, renamed into place once complete
            with staged_output(out, overwrite=overwrite) as tmp:
                if is_store:
                    shutil.copytree(lf_path, tmp)
                elif isinstance(lf, VQSource):  # decoded a uv row at a time, never all at once
                    # (the file's own depth of slabs not estimated now is kept)
                    save_lightfield(streaming_field(lf, getattr(lf, "depth", None)), tmp,
                                    progress=True)
                else:
                    save_lightfield(lf, tmp, progress=True)
                with LightFieldStore.open(tmp) as store:
                    for k, d in depths.items():
                        store.write_depth(k, d)
            target = out
        print(f"{target}: depth of slab(s) {', '.join(map(str, slabs))} stored; render it with "
              f"`lightslab render {target} --mode depth ...`")


def mipmap_cmd(
    lf_path: Annotated[Path, typer.Argument(
        metavar="LF", help="Light field store (not a .lfz: it holds no mipmap).")],
) -> None:
    """Build the 4D mipmap (box-prefiltered pyramid over u, v, s and t) and store it
    alongside the samples, for `lightslab render --mipmap` of minified views.

    Example:
    lightslab mipmap scan.lf
    """
    with user_errors():
        from lightslab.lightfield import MANIFEST_NAME, open_lightfield
        from lightslab.viewer import build_mipmap, save_mipmap

        from ._open import is_lfz

        if is_lfz(lf_path):
            raise CliUsageError(
                f"{lf_path}: a .lfz holds no mipmap; `lightslab render {lf_path} --camera "
                "CAM.json --mipmap` builds one in memory, or decompress it to a store "
                "(`lightslab decompress`) and run `lightslab mipmap` on that")
        if not (lf_path.is_dir() and (lf_path / MANIFEST_NAME).is_file()):
            raise CliUsageError(f"{lf_path}: not a light field store")
        lf = open_lightfield(lf_path)
        t0 = time.perf_counter()
        mm = build_mipmap(lf, progress=True)
        t1 = time.perf_counter()
        save_mipmap(mm, lf_path)
        t2 = time.perf_counter()
        print(f"{lf_path}: mipmap of {len(mm.level_keys)} levels (uv 0..{mm.n_uv_levels - 1} x "
              f"st 0..{mm.n_st_levels - 1}), {mm.extra_bytes / 1e6:.1f} MB; built in "
              f"{t1 - t0:.1f} s, written in {t2 - t1:.1f} s")
