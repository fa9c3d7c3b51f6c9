"""The report's two renderings of the same content: Markdown (``report.md``, plots as
PNG files beside it) and one self-contained HTML page (``report.html``, plots embedded
as base64 PNG, no external resources)."""

from __future__ import annotations

import base64
import html
import math
from typing import Any

from report_model import NOISY_SPREAD, Knob, front


def fmt(x: Any) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if math.isnan(x):
            return "-"
        if math.isinf(x):
            return "exact" if x > 0 else "-inf"
        return f"{x:.4g}"
    return str(x)


def knob_rows(knob: Knob) -> tuple[list[str], list[list[str]]]:
    """Header and cells of a knob's table, fastest first."""
    extra: list[str] = []
    for p in knob.points:
        extra += [k for k in p.extra if k not in extra]
    head = ["setting", knob.time_unit]
    if not knob.cost_only:
        head.append(knob.accuracy_unit)
    head += [*extra, "how noisy"]
    if not knob.cost_only:
        head.append("verdict")
    rows = []
    for p in sorted(knob.points, key=lambda p: (math.isnan(p.time), p.time)):
        r = [p.setting, fmt(p.time)]
        if not knob.cost_only:
            r.append(fmt(p.accuracy))
        r += [fmt(p.extra.get(k)) for k in extra] + [p.noise_note()]
        if not knob.cost_only:
            r.append("never worth it" if p.dominated else "Pareto front")
        rows.append(r)
    return head, rows


def summary(knobs: list[Knob]) -> tuple[list[str], list[list[str]]]:
    """One line per knob: the front from fastest to most accurate, what is never worth
    it, and how many of its figures are noisy."""
    head = ["knob", "Pareto front (fastest to most accurate)", "never worth it", "noisy figures"]
    rows = []
    for k in knobs:
        if k.cost_only:
            pts = sorted((p for p in k.points if math.isfinite(p.time)), key=lambda p: p.time)
            fr = ", ".join(f"{p.setting} {fmt(p.time)}" for p in pts)
            rows.append([k.name, f"cost only ({k.time_unit}): {fr}", "-",
                         f"{sum(p.noisy for p in k.points)} of {len(k.points)}"])
            continue
        fr = ", ".join(f"{p.setting} ({fmt(p.time)} {k.time_unit}, {fmt(p.accuracy)})"
                       for p in front(k))
        never = ", ".join(p.setting for p in k.points if p.dominated) or "none"
        rows.append([k.name, fr or "-", never, f"{sum(p.noisy for p in k.points)} of "
                     f"{len(k.points)}"])
    return head, rows


def md_table(head: list[str], rows: list[list[str]]) -> list[str]:
    def cell(s: str) -> str:
        return s.replace("|", "\\|").replace("\n", " ")

    out = ["| " + " | ".join(map(cell, head)) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
    return out


def preamble(meta: dict[str, Any]) -> list[str]:
    """Plain lines: where, when, how long, what failed, how noise is judged."""
    m = meta["machine"]
    load = m.get("load_avg")
    lines = [
        f"Measured on {m.get('cpu')} ({m.get('cores')} cores), {m.get('platform')}, "
        f"Python {m.get('python')}" + (f"; load average at the start {load[0]:.1f}"
                                       if load else "") + ".",
        f"Date: {meta.get('date')}. Command: `{meta.get('command')}`"
        + (f"; the runs took {meta['wall_s'] / 60:.1f} min in all." if meta.get("wall_s")
           else "."),
        f"Each figure says how it was measured (statistic, runs, the baseline measured in "
        f"the same run). A figure is called noisy when its runs spread by more than "
        f"{100 * NOISY_SPREAD:.0f} % ((max - min) / median) or when it comes from a single "
        "run; on a loaded or 2-core machine many timings are, so read ratios to the same "
        "run's baseline rather than absolute times.",
        "A setting is *never worth it* when another setting of the same knob is at least as "
        "fast and at least as accurate (and, for compression, at least as small), and "
        "strictly better in one.",
    ]
    return lines


def steps_rows(meta: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    head = ["benchmark", "result", "wall s", "command"]
    rows = []
    for s in meta.get("steps", []):
        res = "ok" if s["rc"] == 0 else f"FAILED (exit {s['rc']}): {s.get('last_stderr', '')}"
        rows.append([s["name"], res, fmt(s.get("wall_s")), s.get("command", "")])
    return head, rows


def write_md(knobs: list[Knob], plots: dict[str, str], meta: dict[str, Any],
             missing: list[str]) -> str:
    lines = ["# What accuracy costs in time (measured)", ""]
    lines += [x + "\n" for x in preamble(meta)]
    if meta.get("steps"):
        lines += ["## Runs", "", *md_table(*steps_rows(meta)), ""]
    if missing:
        lines += ["Not measured in this run: " + ", ".join(missing), ""]
    if meta.get("earlier"):
        lines += ["Not run this time, collated from an earlier run: "
                  + ", ".join(meta["earlier"]), ""]
    lines += ["## Summary", "", *md_table(*summary(knobs)), ""]
    for k in knobs:
        lines += [f"## {k.name}", "", f"How: {k.how}. Baseline: {k.baseline}. "
                  f"From `benchmarks/{k.source}.py`.", ""]
        lines += [*md_table(*knob_rows(k)), ""]
        lines += [f"Note: {n}" for n in k.notes] + ([""] if k.notes else [])
        if k.name in plots:
            lines += [f"![{k.name}]({plots[k.name]})", ""]
    return "\n".join(lines)


def _html_table(head: list[str], rows: list[list[str]], verdict_col: int | None) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = []
    for r in rows:
        cls = ' class="never"' if verdict_col is not None and r[verdict_col] == \
            "never worth it" else ""
        # the "how noisy" cell is highlighted where the figure is noisy or its noise unknown
        tds = "".join(f"<td{' class=noisy' if 'NOISY' in c or 'unknown' in c else ''}>"
                      f"{html.escape(c)}</td>" for c in r)
        body.append(f"<tr{cls}>{tds}</tr>")
    return f"<table><tr>{th}</tr>{''.join(body)}</table>"


CSS = """body{font:14px/1.45 system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}
table{border-collapse:collapse;margin:.6em 0;font-size:12.5px}
td,th{border:1px solid #ccc;padding:2px 6px;text-align:left}th{background:#f0f0f0}
tr.never td{color:#888}td.noisy{color:#a05a00}img{max-width:100%;height:auto}
.fail{color:#b00}code{background:#f4f4f4;padding:0 3px}"""


def write_html(knobs: list[Knob], pngs: dict[str, bytes], meta: dict[str, Any],
               missing: list[str]) -> str:
    parts = ["<!doctype html><html><head><meta charset='utf-8'>",
             "<title>What accuracy costs in time</title>", f"<style>{CSS}</style></head><body>",
             "<h1>What accuracy costs in time (measured)</h1>"]
    parts += [f"<p>{html.escape(x)}</p>" for x in preamble(meta)]
    if meta.get("steps"):
        head, rows = steps_rows(meta)
        parts += ["<h2>Runs</h2>", _html_table(head, rows, None)]
    if missing:
        parts.append(f"<p class=fail>Not measured in this run: {html.escape(', '.join(missing))}</p>")
    if meta.get("earlier"):
        parts.append("<p>Not run this time, collated from an earlier run: "
                     f"{html.escape(', '.join(meta['earlier']))}</p>")
    parts += ["<h2>Summary</h2>", _html_table(*summary(knobs), None)]
    for k in knobs:
        head, rows = knob_rows(k)
        parts += [f"<h2>{html.escape(k.name)}</h2>",
                  f"<p>How: {html.escape(k.how)}. Baseline: {html.escape(k.baseline)}. From "
                  f"<code>benchmarks/{html.escape(k.source)}.py</code>.</p>",
                  _html_table(head, rows, None if k.cost_only else len(head) - 1)]
        parts += [f"<p>Note: {html.escape(n)}</p>" for n in k.notes]
        if k.name in pngs:
            b64 = base64.b64encode(pngs[k.name]).decode("ascii")
            parts.append(f"<img alt='{html.escape(k.name)}' src='data:image/png;base64,{b64}'>")
    parts.append("</body></html>")
    return "\n".join(parts)
