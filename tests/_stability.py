"""The numerical-stability suite's measured-error table (``pytest -m stability``).

Each hard case states its bound and asserts it through :func:`record`, which first stores
``(case, worst error, bound)`` in the test report's ``user_properties`` (so the figures
travel from pytest-xdist workers to the controller) and then asserts ``worst <= bound``.
``--stability-report`` prints one row per case at the end of the run; tests marked
``stability`` that measure nothing themselves are listed with the bound their docstring
states. ``--stability-json PATH`` writes the same rows as JSON.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

KEY = "stability"
DOC_KEY = "stability_doc"
REFUSAL_KEY = "stability_refusal"

#: Hypothesis settings of every property in the suite: bounded, reproducible (derandomize
#: gives the same examples in every run and on CI), no deadline (first calls compile).
PROPERTY = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)


def few(n: int) -> settings:
    """:data:`PROPERTY` with ``n`` examples (for properties whose examples cost more)."""
    return settings(PROPERTY, max_examples=n)


@dataclass
class Worst:
    """Largest error seen over a property's examples (NaN counts as infinitely bad)."""

    value: float = 0.0
    n: int = 0
    where: Any = field(default=None, repr=False)

    def observe(self, err: float | np.ndarray, where: Any = None) -> float:
        e = float(np.max(err)) if np.size(err) else 0.0
        if math.isnan(e):
            e = math.inf
        self.n += 1
        if e > self.value:
            self.value, self.where = e, where
        return e


def record(node: pytest.Item, case: str, worst: float, bound: float, unit: str = "") -> None:
    """Store the case's measured worst error for the table, then assert it is within bound."""
    w = float(worst)
    node.user_properties.append((KEY, (case, w, float(bound), unit)))
    assert math.isfinite(w), f"{case}: error is not finite ({w})"
    assert w <= bound, f"{case}: worst error {w:.3g} {unit} exceeds the bound {bound:.3g} {unit}"


class Recorder:
    """The ``record_error`` fixture: ``record_error(case, worst, bound, unit="")`` records
    and asserts one figure; ``with record_error.measure(case, bound) as worst:`` runs a
    property that feeds ``worst.observe(err)`` and records the figure even when the
    property fails (so the table shows how far off it was)."""

    def __init__(self, node: pytest.Item) -> None:
        self.node = node

    def __call__(self, case: str, worst: float, bound: float, unit: str = "") -> None:
        record(self.node, case, worst, bound, unit)

    @contextmanager
    def measure(
        self, case: str, bound: float, worst: Worst | None = None, unit: str = ""
    ) -> Iterator[Worst]:
        w = worst if worst is not None else Worst()
        try:
            yield w
        except BaseException:
            self.node.user_properties.append((KEY, (case, w.value, float(bound), unit)))
            raise
        record(self.node, case, w.value, bound, unit)


    def was_refused(self, case: str, exc: BaseException) -> None:
        """Record that a case whose bound allows a refusal was refused with ``exc``."""
        msg = str(exc).splitlines()[0] if str(exc) else ""
        self.node.user_properties.append((REFUSAL_KEY, (case, type(exc).__name__, msg)))

    @contextmanager
    def refused(self, case: str, exc: type[BaseException], match: str) -> Iterator[None]:
        """A hard case whose bound is a refusal: the block must raise ``exc`` with a message
        matching ``match``; the table shows the refusal and its message."""
        with pytest.raises(exc, match=match) as info:
            yield
        self.was_refused(case, info.value)


@pytest.fixture
def record_error(request: pytest.FixtureRequest) -> Recorder:
    """See :class:`Recorder`."""
    return Recorder(request.node)


# -- pytest hooks (wired in conftest.py) ----------------------------------------------------------


def addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("stability", "numerical-stability suite")
    group.addoption(
        "--stability-report",
        action="store_true",
        help="print each stability case with its measured worst error against its bound",
    )
    group.addoption(
        "--stability-json", metavar="PATH", default=None, help="write the stability rows as JSON"
    )


def makereport(item: pytest.Item, report: pytest.TestReport) -> None:
    """Tag stability-marked tests' call reports with the first docstring line (the bound
    of tests that assert without recording a figure)."""
    if report.when != "call" or item.get_closest_marker("stability") is None:
        return
    fn = getattr(item, "function", None)
    doc = (getattr(fn, "__doc__", None) or "").strip().splitlines()
    report.user_properties.append((DOC_KEY, doc[0].strip() if doc else ""))


def rows_from_reports(reports: Iterable[pytest.TestReport]) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for rep in reports:
        if getattr(rep, "when", None) != "call":
            continue
        props = list(getattr(rep, "user_properties", []) or [])
        doc = next((v for k, v in props if k == DOC_KEY), None)
        cases = [v for k, v in props if k == KEY]
        refusals = [v for k, v in props if k == REFUSAL_KEY]
        if doc is None and not cases and not refusals:
            continue  # not a stability test
        status = "xfail" if hasattr(rep, "wasxfail") and rep.skipped else rep.outcome
        if hasattr(rep, "wasxfail") and rep.passed:
            status = "XPASS"
        test = rep.nodeid.split("::", 1)[-1]
        for case, exc, msg in refusals:
            rows.append({"test": test, "case": case, "worst": None, "bound": None, "unit": "",
                         "status": status, "refused": f"{exc}: {msg}"})
        if not cases and not refusals:
            rows.append({"test": test, "case": f"{test}: {doc}" if doc else test, "worst": None,
                         "bound": None, "unit": "", "status": status})
        for case, worst, bound, unit in cases:
            rows.append({"test": test, "case": case, "worst": worst, "bound": bound,
                         "unit": unit, "status": status})
    rows.sort(key=lambda r: (r["test"], r["case"]))
    return rows


def _fmt(x: float | None) -> str:
    if x is None:
        return "-"
    if x == 0:
        return "0"
    return f"{x:.3g}"


def format_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    head = ("case", "worst", "bound", "unit", "worst/bound", "status")
    body = []
    for r in rows:
        ratio = (
            _fmt(r["worst"] / r["bound"])
            if r["worst"] is not None and r["bound"] not in (None, 0)
            else "-"
        )
        if r.get("refused"):
            body.append((r["case"], "refused", "refuse", "", "-", r["status"]))
            continue
        body.append((r["case"], _fmt(r["worst"]), _fmt(r["bound"]), r["unit"] or "", ratio,
                     r["status"]))
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h)
              for i, h in enumerate(head)]
    widths[0] = min(widths[0], 100)

    def line(cells: Sequence[str]) -> str:
        first = cells[0] if len(cells[0]) <= widths[0] else cells[0][: widths[0] - 1] + "~"
        rest = [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)]
        return "  ".join([first.ljust(widths[0]), *rest])

    out = [line(head), line(["-" * w for w in widths])]
    for r, b in zip(rows, body, strict=True):
        out.append(line(b))
        if r.get("refused"):  # the measured outcome of a refusal case: its message
            out.append("    refused as required: " + r["refused"][:160])
    return out


def terminal_summary(terminalreporter: Any, config: pytest.Config) -> None:
    want_table = config.getoption("stability_report", False)
    json_path = config.getoption("stability_json", None)
    if not (want_table or json_path):
        return
    reports = [r for reps in terminalreporter.stats.values() for r in reps
               if isinstance(r, pytest.TestReport)]
    rows = rows_from_reports(reports)
    if json_path:
        Path(json_path).write_text(json.dumps(rows, indent=1))
    if want_table:
        terminalreporter.section("stability: measured worst error against bound")
        for text in format_table(rows):
            terminalreporter.write_line(text)
        n_meas = sum(r["worst"] is not None for r in rows)
        n_ref = sum(bool(r.get("refused")) for r in rows)
        rest = len(rows) - n_meas - n_ref
        terminalreporter.write_line(
            f"{len(rows)} cases: {n_meas} with a measured figure, {n_ref} refused as their "
            f"bound requires" + (f", {rest} asserting the bound their docstring states" if rest else "")
        )
