"""``lightslab compress`` and ``decompress``: the paper's VQ + entropy coding (issue 6)."""

from __future__ import annotations

import re
import time
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

from ._errors import user_errors
from ._usage import CliUsageError, check_input, check_output, staged_output

console = Console(stderr=True)


class ModeName(StrEnum):
    paper = "paper"
    ordered = "ordered"
    ycc = "ycc"
    residual = "residual"
    predictive = "predictive"
    warp = "warp"


class EntropyName(StrEnum):
    zstd = "zstd"
    gzip = "gzip"
    xz = "xz"
    ppmd = "ppmd"


def _progress() -> tuple[Progress, Any]:
    bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn(
        "{task.completed}/{task.total}"), TimeElapsedColumn(), console=console)
    tasks: dict[str, TaskID] = {}

    def report(stage: str, done: int, total: int) -> None:
        if stage not in tasks:
            tasks[stage] = bar.add_task(stage, total=max(total, 1))
        bar.update(tasks[stage], completed=done, total=max(total, 1))

    return bar, report


def _describe(s: dict[str, Any]) -> str:
    """``mode UxVxTxS k=K`` plus what sets the mode apart (one line, for the console)."""
    V, U, T, S = s["tile"]
    k = f"k={s['codebook']}" + (f"+{s['codebook2']}" if s["mode"] == "residual" else "")
    from lightslab.compression import CompressionSettings

    predicts = CompressionSettings.from_dict(s).predicts
    if s["mode"] == "warp":
        k = "no residual"
    extra = f" refs/{s['ref_spacing']} q{s['ref_quality']}" if predicts else ""
    extra += f" phase/{s['phase_step']}" if predicts and s.get("phase_step") else ""
    extra += f" rd {s['rd_lambda']:g}" if s.get("rd_lambda") else ""
    return f"{s['mode']} {U}x{V}x{T}x{S} {k}{extra} {s['entropy']}"


#: The library's setting names, as the flags that set them.
_FLAGS = ("train_fraction", "codebook2", "codebook", "ref_spacing", "ref_quality", "pred_block",
          "max_disparity", "phase_step", "rd_lambda", "target_ratio", "target_psnr", "budget_s",
          "niter", "shear", "tile")


def as_flags(message: str) -> str:
    """``train_fraction must lie in (0, 1]`` -> ``--train-fraction must lie in (0, 1]``."""
    pattern = r"(?<![\w-])(" + "|".join(_FLAGS) + r")(?![\w-])"
    return re.sub(pattern, lambda m: "--" + m.group(1).replace("_", "-"), message)


def _settings(**kwargs: Any) -> Any:
    from lightslab.compression import CompressionSettings

    try:
        return CompressionSettings(**kwargs)
    except ValueError as exc:  # the library names its fields; the user typed flags
        raise CliUsageError(as_flags(str(exc))) from None


def register(app: typer.Typer) -> None:
    app.command()(compress)
    app.command()(decompress)


def compress(
    lf_path: Annotated[Path, typer.Argument(
        metavar="LF", help="Light field: a store folder, a .lid file or a Stanford folder.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The .lfz file to write.")],
    tile: Annotated[str, typer.Option(
        metavar="UxVxTxS", help="Tile size in samples (paper: 2x2x2x2 or 1x1x2x2).")
    ] = "2x2x2x2",
    codebook: Annotated[int, typer.Option(min=1, max=65536, help="Codewords.")] = 16384,
    codebook2: Annotated[int, typer.Option(
        min=1, max=65536, help="Residual stage codewords (mode residual).")] = 256,
    train_fraction: Annotated[float, typer.Option(
        help="Fraction of the tiles to train on, in (0, 1].")] = 0.05,
    entropy: Annotated[EntropyName, typer.Option(help="Entropy coder.")] = EntropyName.zstd,
    mode: Annotated[ModeName, typer.Option(
        metavar="MODE", help="paper (exact), ordered, ycc, residual, predictive or warp "
        "(predictive without the residual: fastest at high ratios).")] = ModeName.ordered,
    ref_spacing: Annotated[int, typer.Option(
        min=1, help="predictive: one reference view per N x N views.")] = 8,
    ref_quality: Annotated[int, typer.Option(
        min=1, max=101, help="predictive: WebP quality of the references (101: lossless).")
    ] = 90,
    pred_block: Annotated[int, typer.Option(
        help="predictive: st block edge (px, a power of two) sharing one disparity.")] = 4,
    max_disparity: Annotated[float, typer.Option(
        min=0.0, max=31.75, help="predictive: disparity search range, st px per uv step.")
    ] = 8.0,
    phase_step: Annotated[int | None, typer.Option(
        help="predictive/warp: shifts rounded to 1 (quarter), 2 (half) or 4 (whole) quarter "
        "pixels; default 1 for predictive, 2 for warp.")] = None,
    rd_lambda: Annotated[float, typer.Option(
        min=0.0, help="Entropy-constrained encoding: squared error traded per bit (0: off).")
    ] = 0.0,
    target_ratio: Annotated[float | None, typer.Option(
        metavar="R", help="Search modes, codebook sizes, --rd-lambda and reference quality "
        "for the best PSNR at R:1 or a little above (within 5 %), R > 1 (overrides the "
        "mode, tile, codebook and references).")] = None,
    target_psnr: Annotated[float | None, typer.Option(
        metavar="P", help="The same search for the smallest file at P dB or better "
        "(within 0.1 dB).")] = None,
    budget_s: Annotated[float, typer.Option(
        min=1.0, metavar="S", help="Time budget of the --target-ratio / --target-psnr "
        "search, seconds; when it runs out the best file so far is kept and said so.")
    ] = 300.0,
    shear: Annotated[str | None, typer.Option(
        metavar="auto|D", help="Shear tiles along a focal plane: auto, or D st px per uv step.")
    ] = None,
    niter: Annotated[int, typer.Option(min=1, help="k-means iterations.")] = 10,
    seed: Annotated[int, typer.Option(help="Training seed.")] = 0,
    scheduler: Annotated[str | None, typer.Option(
        metavar="ADDRESS", help="dask.distributed scheduler address (default: in-process).")
    ] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing --out.")
                         ] = False,
) -> None:
    """Compress a light field into one .lfz file (VQ + zstd/gzip, O(1) random access).

    The output is checked before any work and written under a temporary name, renamed when
    complete.

    Example:
    lightslab compress scan.lf --target-ratio 100 --out scan.lfz
    """
    with user_errors():
        from lightslab.compression import compress_lightfield, compress_to_target, parse_tile
        from lightslab.lightfield.formats import load_lightfield

        check_output(out, overwrite=overwrite, suffixes=(".lfz",))
        if not 0.0 < train_fraction <= 1.0:
            raise CliUsageError(f"--train-fraction must lie in (0, 1], got {train_fraction:g}")
        if target_ratio is not None and not target_ratio > 1.0:
            raise CliUsageError(f"--target-ratio must exceed 1 (raw bytes / file bytes), "
                                f"got {target_ratio:g}")
        if target_ratio is not None and target_psnr is not None:
            raise CliUsageError("give --target-ratio or --target-psnr, not both")
        if target_psnr is not None and not 0.0 < target_psnr < 1000.0:
            raise CliUsageError(f"--target-psnr must be a positive number of dB, "
                                f"got {target_psnr:g}")
        shear_v: str | float | None = None
        if shear is not None:
            try:
                shear_v = "auto" if shear == "auto" else float(shear)
            except ValueError:
                raise CliUsageError(f"--shear wants auto or a number, got {shear!r}") from None
        try:
            tile_v = parse_tile(tile)
        except ValueError as exc:
            raise CliUsageError(f"--tile {tile}: {exc}") from None
        s = _settings(
            mode=mode.value, tile=tile_v, codebook=codebook, codebook2=codebook2,
            train_fraction=train_fraction, entropy=entropy.value, niter=niter, seed=seed,
            shear=shear_v, ref_spacing=ref_spacing, ref_quality=ref_quality,
            pred_block=pred_block, max_disparity=max_disparity, rd_lambda=rd_lambda,
            phase_step=phase_step,
        )
        check_input(lf_path, "light field (store, .lid file or Stanford folder)")
        t0 = time.perf_counter()
        lf = load_lightfield(lf_path, progress=True)
        load_s = time.perf_counter() - t0
        bar, report = _progress()
        with bar, staged_output(out) as tmp:
            if target_ratio is not None or target_psnr is not None:
                res, tried = compress_to_target(
                    lf, tmp, ratio=target_ratio, psnr_db=target_psnr, base=s,
                    budget_s=budget_s, scheduler=scheduler, progress=report,
                    on_trial=lambda t: console.print(
                        f"  {t.stage} {_describe(t.settings.to_dict())}: {t.psnr_db:.2f} dB "
                        f"at {t.ratio:.1f}:1 ({t.time_s:.1f} s)"))
            else:
                res = compress_lightfield(lf, tmp, s, scheduler, report)
        res.path = out
        if target_ratio is not None or target_psnr is not None:
            goal = (f"{target_ratio:g}:1" if target_ratio is not None
                    else f"{target_psnr:g} dB")
            print(f"search for {goal}: {len(tried)} trials in {res.times_s['search']:.1f} s "
                  f"(budget {budget_s:g} s); chosen {_describe(res.settings.to_dict())}")
            for note in res.notes:
                print(f"note: {note}")
        t = res.times_s
        print(f"{out}: {res.file_bytes / 1e6:.3f} MB, ratio {res.ratio:.1f}:1 "
              f"({res.bits_per_sample:.3f} bits/sample), PSNR {res.psnr_db:.2f} dB, "
              f"mode {_describe(res.settings.to_dict())}")
        pred_s = f", predict {t['predict']:.1f} s" if t.get("predict") else ""
        print(f"times: load {load_s:.1f} s{pred_s}, train {t['train']:.1f} s, encode "
              f"{t['encode']:.1f} s, write {t['write']:.1f} s")
        if res.settings.mode == "predictive":
            print("note: predictive files buy rate with fetch time (each sample adds a "
                  "reference pixel to a residual codeword), so they render 2-8x slower "
                  "than paper or ordered files; benchmarks/compression.py measures both. "
                  "For the fastest viewing, compress with --mode warp (high ratios) or "
                  "--mode ordered.")


def decompress(
    lfz: Annotated[Path, typer.Argument(metavar="X.lfz", help="The compressed light field.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The store folder to write.")],
    reference: Annotated[Path | None, typer.Option(
        help="The original light field to measure PSNR against (default: the PSNR recorded "
        "at compression).")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing --out.")
                         ] = False,
) -> None:
    """Decompress a .lfz file into a light field store (every sample dequantised).

    The output and the reference's shape are checked before any work.

    Example:
    lightslab decompress scan.lfz --reference scan.lf --out scan_decoded.lf
    """
    with user_errors():
        from lightslab.compression import psnr, raw_bytes, read_lfz
        from lightslab.lightfield import LightField, save_lightfield

        check_output(out, overwrite=overwrite, folder=True)
        check_input(lfz, ".lfz file")
        t0 = time.perf_counter()
        src, header = read_lfz(lfz)
        load_s = time.perf_counter() - t0
        ref_lf = None
        if reference is not None:
            from lightslab.lightfield.formats import load_lightfield

            check_input(reference, "light field", "--reference")
            ref_lf = load_lightfield(reference)
            ours = [s.shape for s in src.slabs]
            theirs = [s.shape for s in ref_lf.slabs]
            if ours != theirs:
                raise CliUsageError(
                    f"--reference {reference}: slabs (NV, NU, NT, NS) {theirs} do not match "
                    f"{lfz}'s {ours}")
        bar, report = _progress()
        samples = []
        t_dec = time.perf_counter()
        with bar:
            for k in range(len(src.slabs)):
                report("dequantise", k, len(src.slabs))
                samples.append(src.decode_slab(k))
            report("dequantise", len(src.slabs), len(src.slabs))
        lf = LightField(list(src.slabs), samples, dict(src.metadata), src.background_rgb,
                        depth=getattr(src, "depth", None))
        t1 = time.perf_counter()
        dec_s = t1 - t_dec
        save_lightfield(lf, out, overwrite=overwrite, progress=True)
        write_s = time.perf_counter() - t1
        if ref_lf is not None:
            p = psnr(ref_lf, lf)
            how = f"against {reference}"
        else:
            p = header.stats.get("psnr_db")
            p = float("inf") if p is None and header.stats.get("mse") == 0 else p
            how = "recorded at compression"
        ratio = raw_bytes(src) / lfz.stat().st_size
        ptxt = "unknown" if p is None else f"{float(p):.2f} dB"
        print(f"{out}: {len(src.slabs)} slab(s), {src.n_samples / 1e6:.1f} M samples; "
              f"ratio {ratio:.1f}:1, PSNR {ptxt} ({how})")
        print(f"times: load (entropy decode) {load_s:.2f} s, dequantise {dec_s:.2f} s, "
              f"write {write_s:.1f} s")
