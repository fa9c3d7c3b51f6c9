"""``lightslab import``, ``export`` and ``info``: light field formats and stores.

``export`` takes a store path or a daemon scan id (looked up in ``STATE_DIR/journal.sqlite``,
``--state-dir`` / ``LIGHTSLAB_STATE_DIR``): ``stanford`` and ``lightpack`` write the
reprojected slabs, ``nerfstudio`` and ``colmap`` the raw captures with their gantry poses
(object frame, metres; see :func:`lightslab.daemon.export_scan`)."""

from __future__ import annotations

import contextlib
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
from ._usage import CliUsageError, check_input, check_output, staged_output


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
    """What ``info --json`` prints, for a store, a ``.lid`` file or a Stanford folder.

    Keys: ``slabs`` (each :meth:`LightSlab.to_dict`), ``n_slabs``, ``n_images``,
    ``n_samples``, ``sample_bytes`` (uncompressed RGB), ``missing_images``,
    ``background_rgb``, ``metadata``, ``path``, ``kind`` (``store``/``lightpack``/
    ``stanford``); for a store also ``format_version``, ``disk_bytes``, ``depth_slabs``
    (slabs with a depth channel), ``mipmap_levels`` (0: none) and, with
    ``verify``, ``verified``.
    """
    out: dict[str, Any] = {}
    if path.is_dir() and (path / MANIFEST_NAME).is_file():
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
        raise FormatError(f"{path}: no such light field (store, .lid file or Stanford folder)")
    else:
        raise FormatError(f"{path}: not a light field store, .lid file or Stanford folder")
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
    if "depth_slabs" in info:  # a store: the optional channels
        depth = info["depth_slabs"]
        console.print("depth: " + (f"slabs {depth}" if depth else
                                   "none (`lightslab depth` computes it)")
                      + f"; mipmap: {info['mipmap_levels'] or 'none'}"
                      + (" levels" if info["mipmap_levels"] else ""))
    if info.get("verified"):
        console.print("[green]every image's checksum verified[/]")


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
                help="A daemon scan id (looked up in STATE_DIR's journal) or a light field store.",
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
        """Export a store or a scan: its slabs (Stanford folder, lightpack .lid) or its raw
        captures with poses (nerfstudio transforms.json, COLMAP text model).

        A new --out folder is written under a temporary name and renamed when complete.

        Example:
        lightslab export scan.lf --format stanford --slab 0 --out scan_stanford
        """
        with user_errors():
            check_output(out, overwrite=True, folder=True)
            if jpeg_quality < 1 or jpeg_quality > 100:
                raise CliUsageError(f"--jpeg-quality must lie in 1..100, got {jpeg_quality}")
            lf = resolve_scan(scan, state_dir or default_state_dir())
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
            field = open_lightfield(lf, verify=True)
            n_slabs = len(field.slabs)
            if fmt is ExportFormat.stanford and slab is None and n_slabs != 1:
                raise CliUsageError(f"--format stanford holds one slab and {scan} has "
                                    f"{n_slabs}: add --slab K (0..{n_slabs - 1})")
            if slab is not None and not 0 <= slab < n_slabs:
                raise CliUsageError(f"--slab {slab}: {scan} has {n_slabs} slab(s), "
                                    f"0..{n_slabs - 1}")
            # a new folder is staged; into an existing one (--overwrite) files are replaced
            target = contextlib.nullcontext(out) if out.exists() else staged_output(out)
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
        lf: Annotated[
            Path, typer.Argument(help="Light field store (or a .lid file or Stanford folder).")
        ],
        as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
        verify: Annotated[
            bool, typer.Option("--verify", help="Also check every image's checksum (store).")
        ] = False,
    ) -> None:
        """Summarise a light field: slabs, sample counts, sizes, provenance.

        Example:
        lightslab info scan.lf --verify
        """
        with user_errors():
            info = info_dict(lf, verify=verify)
            if as_json:
                typer.echo(json.dumps(info, indent=2))
            else:
                _print_summary(Console(), str(lf), info)
