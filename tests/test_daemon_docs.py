"""docs/daemon.md carries the state diagram and the recipe reference as the code has them."""

from __future__ import annotations

from pathlib import Path

from lightslab.daemon import transitions_table
from lightslab.daemon._diagram import fill_docs, recipe_reference, state_diagram_mermaid

DOC = Path(__file__).resolve().parents[1] / "docs" / "daemon.md"


def test_docs_are_generated_from_the_code() -> None:
    text = DOC.read_text()
    assert fill_docs(text) == text, "run: python -m lightslab.daemon._diagram docs/daemon.md"
    diagram = state_diagram_mermaid()
    assert diagram in text
    for src, event, dst in transitions_table():
        assert f"{src} --> {dst}: {event}" in diagram
    assert recipe_reference() in text
    states = {s for s, _, _ in transitions_table()} | {d for _, _, d in transitions_table()}
    assert states == {"idle", "homing", "ready", "scanning", "pausing", "paused", "suspended",
                      "completing", "done", "aborting", "aborted", "faulted", "estopped",
                      "interrupted"}
