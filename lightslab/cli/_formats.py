"""``lightslab import``, ``export`` and ``info``: light field formats and stores.

``export`` takes a store path or a daemon scan id (looked up in ``STATE_DIR/journal.sqlite``,
``--state-dir`` / ``LIGHTSLAB_STATE_DIR``): ``stanford`` and ``lightpack`` write the
reprojected slabs, ``nerfstudio`` and ``colmap`` the raw captures with their gantry poses
(object frame, metres; see :func:`lightslab.daemon.export_scan`)."""

from __future__ import annotations

import json
import math
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from lightslab.daemon import export_scan, resolve_scan
from lightslab.lightfield import MANIFEST_NAME, LightFieldStore, LightSlab, open_lightfield
from lightslab.lightfield.formats import (
    FormatError,
    plan_import,
    write_lightpack,
    write_stanford,
)

from ._daemon import StateDirOpt, default_state_dir
from ._errors import user_errors
from ._open import ACCEPTED, LF_HELP, is_lfz, lfz_info, lfz_note, open_lfz, streaming_field
from ._usage import CliUsageError, check_input, check_output, staged_into, staged_output


class SourceFormat(StrEnum):
    stanford = "stanford"
    lightpack = "lightpack"


class ExportFormat(StrEnum):
    stanford = "stanford"
    lightpack = "lightpack"
    nerfstudio = "nerfstudio"
    colmap = "colmap"


class ImageFormat(StrEnum):
    png = "png"
    jpg = "jpg"
    tif = "tif"


def _mb(n_bytes: float) -> str:
    return f"{n_bytes / 1e6:.1f}"


def _slab_row(k: int, slab: LightSlab) -> list[str]:
    nv, nu, nt, ns = slab.shape
    planes = []
    for label, quad in (("uv", slab.uv), ("st", slab.st)):
        if quad.at_infinity:
            planes.append(f"{label} at infinity")
    return [
        str(k),
        slab.name,
        f"{nu} x {nv}",
        f"{ns} x {nt}",
        str(nu * nv),
        _mb(nv * nu * nt * ns * 3),
        ", ".join(planes) or "finite",
    ]


def info_dict(path: Path, verify: bool = False) -> dict[str, Any]:
    """What ``info --json`` prints, for a ``.lfz`` file, a store, a ``.lid`` file or a
    Stanford folder.

    Keys: ``slabs`` (each :meth:`LightSlab.to_dict`), ``n_slabs``, ``n_images``,
    ``n_samples``, ``sample_bytes`` (uncompressed RGB), ``missing_images``,
    ``background_rgb``, ``metadata``, ``path``, ``kind`` (``lfz``/``store``/``lightpack``/
    ``stanford``); for a store also ``format_version``, ``disk_bytes``, ``depth_slabs``
    (slabs with a depth channel), ``mipmap_levels`` (0: none) and, with
    ``verify``, ``verified``; for a ``.lfz`` the keys of :func:`~._open.lfz_info` (its
    settings, stages, layout, ratio and section sizes; never a full decompression).
    """
    out: dict[str, Any] = {}
    if is_lfz(path):  # read in place: the file's settings, layout and sections
        out, source = lfz_info(path)
        slabs, metadata, bg, missing = source.slabs, source.metadata, source.background_rgb, 0
    elif path.is_dir() and (path / MANIFEST_NAME).is_file():
        store = LightFieldStore.open(path, mode="r")
        slabs, metadata, bg = store.slabs, store.metadata, store.background_rgb
        missing = len(store.missing_images())
        out.update(kind="store", format_version=store.format_version)
        out["disk_bytes"] = store.disk_bytes()
        out["depth_slabs"] = [k for k in range(len(slabs)) if store.has_depth(k)]
        levels = store.mipmap_levels()
        out["mipmap_levels"] = len(levels) if levels is not None else 0
        if verify:
            store.to_lightfield(verify=True, allow_missing=True)
            out["verified"] = True
    elif path.is_file() and path.suffix.lower() == ".lid":
        plan = plan_import("lightpack", path)
        slabs, metadata, bg, missing = plan.slabs, plan.metadata, plan.background_rgb, 0
        out["kind"] = "lightpack"
    elif path.is_dir():
        plan = plan_import("stanford", path)
        slabs, metadata, bg, missing = plan.slabs, plan.metadata, plan.background_rgb, 0
        out["kind"] = "stanford"
    elif not path.exists():
        raise FormatError(f"{path}: no such light field ({ACCEPTED})")
    else:
        raise FormatError(f"{path}: not a light field ({ACCEPTED})")
    n_samples = int(sum(math.prod(s.shape) for s in slabs))
    return {
        "slabs": [s.to_dict() for s in slabs],
        "n_slabs": len(slabs),
        "n_images": int(sum(s.shape[0] * s.shape[1] for s in slabs)),
        "n_samples": n_samples,
        "sample_bytes": 3 * n_samples,
        "missing_images": missing,
        "background_rgb": list(bg),
        "metadata": metadata,
        "path": str(path),
        **out,
    }


def _print_summary(console: Console, title: str, info: dict[str, Any]) -> None:
    slabs = [LightSlab.from_dict(d) for d in info["slabs"]]
    table = Table(title=title)
    for col in ("slab", "name", "uv (U x V)", "st (S x T)", "images", "MB", "planes"):
        table.add_column(col, justify="right" if col in ("slab", "images", "MB") else "left")
    for k, slab in enumerate(slabs):
        table.add_row(*_slab_row(k, slab))
    console.print(table)
    console.print(
        f"{info['n_images']} images, {info['n_samples']:,} samples, "
        f"{_mb(info['sample_bytes'])} MB uncompressed"
        + (f", {_mb(info['disk_bytes'])} MB on disk" if "disk_bytes" in info else "")
    )
    if info.get("missing_images"):
        console.print(f"[yellow]{info['missing_images']} images not written yet[/]")
    meta = info["metadata"]
    source = meta.get("source") if isinstance(meta, dict) else None
    if isinstance(source, dict):  # an import: {format, path, ...}
        console.print(f"source: {source.get('format', '?')} {source.get('path', '')}")
        if source.get("alpha_dropped_slabs"):
            console.print(f"alpha channel dropped for slabs {source['alpha_dropped_slabs']}")
    elif source:  # a simulated or decompressed store names its source in words
        console.print(f"source: {source}")
    console.print(f"background: {tuple(info['background_rgb'])}")
    if info.get("kind") == "lfz":
        _print_lfz(console, info)
    elif "depth_slabs" in info:  # a store: the optional channels
        depth = info["depth_slabs"]
        console.print("depth: " + (f"slabs {depth}" if depth else
                                   "none (`lightslab depth` computes it)")
                      + f"; mipmap: {info['mipmap_levels'] or 'none'}"
                      + (" levels" if info["mipmap_levels"] else ""))
    if info.get("verified") and info.get("kind") != "lfz":
        console.print("[green]every image's checksum verified[/]")


def _print_lfz(console: Console, info: dict[str, Any]) -> None:
    """The ``.lfz`` part of ``info``: settings, figures recorded, stages, layout, sections."""

    def say(text: str) -> None:
        console.print(text, soft_wrap=True)  # one line each, as scripts read them

    st = info["settings"]
    psnr = info["psnr_db"]
    ptxt = "not recorded" if psnr is None else f"{float(psnr):.2f} dB (recorded at compression)"
    say(f".lfz version {info['container_version']}: mode {st.get('mode', '?')}, "
        f"{info['entropy']}; ratio {info['ratio']:.1f}:1, PSNR {ptxt}")
    for j, stage in enumerate(info["stages"]):
        say(f"stage {j}: tile {'x'.join(map(str, stage['tile']))} (V x U x T x S), "
            f"{stage['n_codewords']} codewords, {stage['index_bytes']}-byte indices")
    p = info["prediction"]
    if p is not None:
        say(f"prediction: {sum(p['n_refs'])} {p['ref_codec']} reference views, blocks "
            f"of {p['block_uv']} x {p['block_uv']} views x {p['block_st']} x "
            f"{p['block_st']} st px, {p['n_disp']} disparities, phase step "
            f"{p['phase_step'] / 4:g} px")
    depth = info["depth_slabs"]
    say("depth: " + (f"slabs {depth}" if depth else "none"))
    say(f"layout: {info['layout']} (read in place: random access, no full decompression)")
    table = Table(title="sections")
    for col in ("section", "count", "stored KB", "raw KB", "% of file"):
        table.add_column(col, justify="left" if col == "section" else "right")
    table.add_row("header", "1", f"{info['header_bytes'] / 1e3:.1f}", "",
                  f"{100 * info['header_bytes'] / info['file_bytes']:.1f}")
    for row in info["sections"]:
        table.add_row(row["section"], str(row["count"]), f"{row['stored_bytes'] / 1e3:.1f}",
                      f"{row['raw_bytes'] / 1e3:.1f}",
                      f"{100 * row['stored_bytes'] / info['file_bytes']:.1f}")
    console.print(table)
    say("[green]every section's checksum verified (always, on reading a .lfz)[/]")


def register(app: typer.Typer) -> None:
    @app.command("import")
    def import_cmd(
        fmt: Annotated[
            SourceFormat,
            typer.Argument(metavar="FORMAT", help="Source format: stanford or lightpack."),
        ],
        src: Annotated[
            Path,
            typer.Argument(metavar="SRC", help="Stanford archive folder, or a lightpack .lid file."),
        ],
        out: Annotated[Path, typer.Option("--out", "-o", help="Light field store to create.")],
        overwrite: Annotated[
            bool, typer.Option("--overwrite", help="Replace an existing store at --out.")
        ] = False,
        progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    ) -> None:
        """Import a Stanford archive folder or a lightpack .lid into a light field store.

        Example:
        lightslab import stanford lego-knights-17x17 --out lego.lf
        """
        with user_errors():
            check_input(src, "Stanford folder" if fmt is SourceFormat.stanford else ".lid file")
            check_output(out, overwrite=overwrite, folder=True)
            plan = plan_import(fmt.value, src)
            plan.to_store(out, overwrite=overwrite, progress=progress)
            _print_summary(Console(), f"imported {src} -> {out}", info_dict(out))

    @app.command("export")
    def export_cmd(
        scan: Annotated[
            str,
            typer.Argument(
                metavar="SCAN|LF",
                help="A daemon scan id (looked up in STATE_DIR's journal), a light field "
                "store or a .lfz file (decoded view by view: random access, bounded memory).",
            ),
        ],
        fmt: Annotated[
            ExportFormat,
            typer.Option(
                "--format",
                "-f",
                metavar="FORMAT",
                help="stanford or lightpack (the slabs), nerfstudio or colmap (the raw captures "
                "with their gantry poses; object frame, metres).",
            ),
        ],
        out: Annotated[Path, typer.Option("--out", "-o", help="Folder to write into.")],
        image_format: Annotated[
            ImageFormat | None,
            typer.Option(
                "--image-format",
                help="Image files: png|jpg for stanford (default png), tif|png for "
                "lightpack (default tif). png and tif are lossless.",
            ),
        ] = None,
        slab: Annotated[
            int | None,
            typer.Option(help="Slab to export (stanford holds one slab)."),
        ] = None,
        overwrite: Annotated[
            bool,
            typer.Option(
                "--overwrite",
                help="Replace existing files in --out (nerfstudio, colmap: an earlier export).",
            ),
        ] = False,
        jpeg_quality: Annotated[int, typer.Option(help="JPEG quality (jpg only).")] = 95,
        progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
        state_dir: StateDirOpt = None,
    ) -> None:
        """Export a store, a .lfz or a scan: its slabs (Stanford folder, lightpack .lid) or
        its raw captures with poses (nerfstudio transforms.json, COLMAP text model; scans
        only).

        A new --out folder is written under a temporary name and renamed when complete.

        Example:
        lightslab export scan.lf --format stanford --slab 0 --out scan_stanford
        """
        with user_errors():
            check_output(out, overwrite=True, folder=True)
            if jpeg_quality < 1 or jpeg_quality > 100:
                raise CliUsageError(f"--jpeg-quality must lie in 1..100, got {jpeg_quality}")
            lf = resolve_scan(scan, state_dir or default_state_dir())
            lfz = is_lfz(lf)
            if lfz and fmt in (ExportFormat.nerfstudio, ExportFormat.colmap):
                raise CliUsageError(f"{lf}: --format {fmt.value} exports a scan's raw captures; "
                                    "a .lfz holds only the slabs (use --format stanford or "
                                    "lightpack)")
            if fmt in (ExportFormat.nerfstudio, ExportFormat.colmap):
                if image_format is not None or slab is not None:
                    raise CliUsageError(
                        f"--image-format and --slab are for stanford and lightpack; {fmt.value} "
                        "exports the raw PNG captures"
                    )
                dataset = "nerfstudio" if fmt is ExportFormat.nerfstudio else "colmap"
                result = export_scan(lf, out, dataset, overwrite=overwrite, progress=progress)
                typer.echo(result.summary())
                return
            if lfz:  # each view decoded as it is written: never the whole field at once
                source = open_lfz(lf)[0]
                field = streaming_field(source)
                Console(stderr=True, soft_wrap=True).print(lfz_note(lf, source))
            else:
                field = open_lightfield(lf, verify=True)
            n_slabs = len(field.slabs)
            if fmt is ExportFormat.stanford and slab is None and n_slabs != 1:
                raise CliUsageError(f"--format stanford holds one slab and {scan} has "
                                    f"{n_slabs}: add --slab K (0..{n_slabs - 1})")
            if slab is not None and not 0 <= slab < n_slabs:
                raise CliUsageError(f"--slab {slab}: {scan} has {n_slabs} slab(s), "
                                    f"0..{n_slabs - 1}")
            # staged either way: an error or Ctrl-C leaves an existing --out as it was
            target = (staged_into(out, overwrite=overwrite) if out.exists()
                      else staged_output(out))
            if fmt is ExportFormat.stanford:
                with target as dest:
                    files = write_stanford(
                        field,
                        dest,
                        image_format=(image_format or ImageFormat.png).value,
                        slab=slab,
                        overwrite=overwrite,
                        jpeg_quality=jpeg_quality,
                        progress=progress,
                    )
                typer.echo(f"wrote {len(files)} images to {out}")
            else:
                if slab is not None:
                    raise CliUsageError("--slab is for stanford; a .lid holds every slab")
                with target as dest:
                    lid = out / write_lightpack(
                        field,
                        dest,
                        image_format=(image_format or ImageFormat.tif).value,
                        overwrite=overwrite,
                        progress=progress,
                    ).relative_to(dest)
                n = sum(s.shape[0] * s.shape[1] for s in field.slabs)
                typer.echo(f"wrote {lid} and {n} images")

    @app.command("info")
    def info_cmd(
        lf: Annotated[Path, typer.Argument(metavar="LF", help=LF_HELP)],
        as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
        verify: Annotated[
            bool, typer.Option("--verify", help="Also check every image's checksum (store; "
                               "a .lfz's sections are always checked).")
        ] = False,
    ) -> None:
        """Summarise a light field: slabs, sample counts, sizes, provenance; for a .lfz
        also its settings, recorded ratio and PSNR, layout and the size of each section.

        Example:
        lightslab info scan.lf --verify
        """
        with user_errors():
            info = info_dict(lf, verify=verify)
            if as_json:
                typer.echo(json.dumps(info, indent=2))
            else:
                _print_summary(Console(), str(lf), info)
