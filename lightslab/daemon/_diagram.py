"""The state diagram and the recipe reference of ``docs/daemon.md``, generated from the
code (the machine's transitions, the recipe's models) so the docs cannot drift; a test
compares them with the file."""

from __future__ import annotations

import typing
from typing import Any

from pydantic import BaseModel

from ._recipe import Recipe
from ._runner import transitions_table


def state_diagram_mermaid() -> str:
    """A Mermaid ``stateDiagram-v2`` of every transition, labelled with its event.
    ``fault`` and ``estop`` reach most states; they are drawn once per source state."""
    lines = ["```mermaid", "stateDiagram-v2", "    [*] --> idle"]
    lines += [f"    {src} --> {dst}: {event}" for src, event, dst in transitions_table()]
    lines.append("```")
    return "\n".join(lines)


def _default(field: Any) -> str:
    if field.is_required():
        return "required"
    if field.default_factory is not None:
        return repr(field.default_factory())
    d = field.default
    if isinstance(d, BaseModel):
        return "(section)"
    return "required" if d is ... else repr(d)


def recipe_reference() -> str:
    """A Markdown table of every recipe key with its default and meaning."""
    rows = ["| key | default | meaning |", "|---|---|---|"]

    def walk(model: type[BaseModel], prefix: str) -> None:
        for name, f in model.model_fields.items():
            ann = f.annotation
            key = f"{prefix}{name}"
            inner = [a for a in typing.get_args(ann) if isinstance(a, type) and issubclass(a, BaseModel)]
            if inner:  # an optional section: document its keys too
                doc = (inner[0].__doc__ or "").strip().splitlines()[0]
                rows.append(f"| `{key}` | `None` | {doc} |")
                walk(inner[0], f"{key}.")
            elif isinstance(ann, type) and issubclass(ann, BaseModel):
                doc = (ann.__doc__ or "").strip().splitlines()[0]
                rows.append(f"| `{key}` | (section) | {doc} |")
                walk(ann, f"{key}.")
            else:
                desc = (f.description or "").replace("|", "/")
                rows.append(f"| `{key}` | `{_default(f)}` | {desc} |")

    walk(Recipe, "")
    return "\n".join(rows)


BLOCKS = {"state-diagram": state_diagram_mermaid, "recipe-reference": recipe_reference}


def fill_docs(text: str) -> str:
    """Replace each ``<!-- NAME -->`` ... ``<!-- /NAME -->`` block (or a bare
    ``<!-- NAME -->`` marker) with the generated content."""
    import re

    for name, make in BLOCKS.items():
        body = f"<!-- {name} -->\n{make()}\n<!-- /{name} -->"
        pat = re.compile(rf"<!-- {name} -->(?:.*?<!-- /{name} -->)?", re.S)
        text = pat.sub(lambda _m, body=body: body, text, count=1)
    return text


if __name__ == "__main__":  # python -m lightslab.daemon._diagram docs/daemon.md
    import sys
    from pathlib import Path

    path = Path(sys.argv[1])
    path.write_text(fill_docs(path.read_text()))
