"""YAML files validated into pydantic models, every problem at its ``file:line:column``.

Rig files, scenes, boards, calibration files and recipes are all read through
:func:`load_yaml_model` (or :func:`parse_yaml_model` for text that arrived another way):

* a YAML syntax error is one line, ``file:line:column: YAML syntax error: <problem>``;
* a key given twice in one mapping is an error at its second occurrence;
* each validation error becomes ``file:line:column: field.path: message``, joined with
  ``"; "`` so the whole report stays one line. Lines and columns are 1-based; an unknown
  key (models use ``extra="forbid"``) points at the key, any other error at the value;
* a cross-field check in a validator raises :class:`FieldError` with locations relative to
  the validated value, so its error lands on the line of the field it is about.

Errors are :class:`YamlError` (a :class:`~lightslab.lightfield.LightslabError` and a
``ValueError``) unless the caller names its own error class.
"""

from __future__ import annotations

import difflib
import types
import typing
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from ._errors import LightslabError

Loc = tuple[str | int, ...]


class YamlError(LightslabError, ValueError):
    """A YAML file that cannot be used; the message starts with ``file:line:column:``.
    ``problems`` lists each ``(line, column, field, message)``."""

    def __init__(self, message: str,
                 problems: Sequence[tuple[int, int, str, str]] = ()) -> None:
        super().__init__(message)
        self.problems = list(problems)


class FieldError(ValueError):
    """Raised inside a pydantic validator for problems below the validated value: each
    ``(loc, message)`` or ``(loc, message, at_key)`` has ``loc`` relative to that value
    (keys and list indices); ``at_key`` points at the key rather than its value (an
    unknown key)."""

    def __init__(self, *problems: tuple[Loc, str] | tuple[Loc, str, bool]) -> None:
        self.problems: list[tuple[Loc, str, bool]] = [
            (p[0], p[1], bool(p[2]) if len(p) > 2 else False) for p in problems]
        super().__init__("; ".join((".".join(map(str, loc)) + ": " if loc else "") + msg
                                   for loc, msg, _ in self.problems))


def parse_yaml(text: str, source: str,
               error: type[Exception] = YamlError) -> tuple[Any, yaml.Node | None]:
    """The data and the node tree (for line marks) of YAML ``text``; ``source`` names it."""
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else f"{source}:1:1"
        what = exc.problem or exc.context or "cannot parse"
        raise error(f"{where}: YAML syntax error: {what}") from None
    except yaml.YAMLError as exc:  # reader errors: bytes that are not text
        raise error(f"{source}:1:1: YAML syntax error: {' '.join(str(exc).split())}") from None
    dup = _duplicate_key(node)
    if dup is not None:
        k, mark = dup
        raise error(f"{source}:{mark.line + 1}:{mark.column + 1}: {k}: key given twice")
    return data, node


def _duplicate_key(node: yaml.Node | None) -> tuple[str, yaml.Mark] | None:
    if isinstance(node, yaml.MappingNode):
        seen: set[str] = set()
        for k, v in node.value:
            if isinstance(k, yaml.ScalarNode):
                if k.value in seen:
                    return k.value, k.start_mark
                seen.add(k.value)
            found = _duplicate_key(v)
            if found is not None:
                return found
    elif isinstance(node, yaml.SequenceNode):
        for v in node.value:
            found = _duplicate_key(v)
            if found is not None:
                return found
    return None


def locate(node: yaml.Node | None, loc: Loc, at_key: bool = False) -> tuple[int, int]:
    """1-based ``(line, column)`` of the YAML node at ``loc`` (keys and list indices).

    The value's mark, or its key's where the value is a mapping or ``at_key`` (an unknown
    key is pointed at, not its value); where ``loc`` leaves the tree (a missing key), the
    deepest node on the way."""
    if node is None:
        return 1, 1
    mark = node.start_mark
    for i, key in enumerate(loc):
        nxt: yaml.Node | None = None
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value == str(key):
                    mark, nxt = k.start_mark, v
                    break
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) \
                and 0 <= key < len(node.value):
            item: yaml.Node = node.value[key]
            mark, nxt = item.start_mark, item
        if nxt is None:
            break
        node = nxt
        last = i == len(loc) - 1
        if not isinstance(node, yaml.MappingNode) and not (at_key and last):
            mark = node.start_mark
    return mark.line + 1, mark.column + 1


def _field_names(model: type[BaseModel], loc: Loc) -> list[str]:
    """Field names of the model that holds ``loc[-1]`` (best effort, for suggestions)."""
    tp: Any = model
    for key in loc[:-1]:
        tp = _unwrap(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            f = tp.model_fields.get(str(key))
            if f is None:
                return []
            tp = f.annotation
        else:
            origin, args = typing.get_origin(tp), typing.get_args(tp)
            if origin in (dict, typing.Mapping) and len(args) == 2:
                tp = args[1]
            elif origin in (list, tuple, Sequence) and args:
                tp = args[0]
            else:
                return []
    tp = _unwrap(tp)
    return list(tp.model_fields) if isinstance(tp, type) and issubclass(tp, BaseModel) else []


def _unwrap(tp: Any) -> Any:
    """``X | None`` -> ``X``; an annotated type -> its type."""
    if typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return _unwrap(args[0])
    return tp


def _problems(exc: ValidationError, model: type[BaseModel]) -> Iterable[tuple[Loc, str, bool]]:
    """``(loc, message, at_key)`` of each error, :class:`FieldError` expanded."""
    for err in exc.errors():
        loc: Loc = tuple(err["loc"])
        cause = (err.get("ctx") or {}).get("error")
        if err["type"] == "value_error" and isinstance(cause, FieldError):
            for sub, msg, at_key in cause.problems:
                yield (*loc, *sub), msg, at_key
            continue
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
            close = difflib.get_close_matches(str(loc[-1]), _field_names(model, loc), n=1)
            if close:
                msg += f" (did you mean {close[0]!r}?)"
            yield loc, msg, True
            continue
        msg = err["msg"]
        if err["type"] == "literal_error":
            msg += f", got {err.get('input')!r}"
        for prefix in ("Value error, ", "Assertion failed, "):
            msg = msg.removeprefix(prefix)
        yield loc, msg, False


def validate_node[M: BaseModel](model: type[M], data: Any, node: yaml.Node | None,
                                source: str, error: type[Exception] = YamlError,
                                context: dict[str, Any] | None = None) -> M:
    """``model.model_validate(data)`` with each error as ``source:line:column: field: msg``."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise error(f"{source}:1:1: expected a mapping of keys, got {type(data).__name__}")
    try:
        return model.model_validate(data, context=context)
    except ValidationError as exc:
        out: list[tuple[int, int, str, str]] = []
        for loc, msg, at_key in _problems(exc, model):
            line, col = locate(node, loc, at_key)
            out.append((line, col, ".".join(map(str, loc)) or "(top level)", msg))
        # Data that came without YAML (a JSON body) has no lines to name.
        text = "; ".join(f"{source}:{ln}:{c}: {f}: {m}" if node is not None else
                         f"{source}: {f}: {m}" for ln, c, f, m in out)
        err = error(text)
        if isinstance(err, YamlError):
            err.problems = out
        raise err from None


def parse_yaml_model[M: BaseModel](text: str, model: type[M], source: str,
                                   error: type[Exception] = YamlError,
                                   context: dict[str, Any] | None = None) -> M:
    """A model from YAML ``text``; ``source`` names it in errors."""
    data, node = parse_yaml(text, source, error)
    return validate_node(model, data, node, source, error, context)


def load_yaml_model[M: BaseModel](path: str | Path, model: type[M],
                                  error: type[Exception] = YamlError,
                                  context: dict[str, Any] | None = None) -> M:
    """The model in the YAML file at ``path``. A file that cannot be read raises its
    ``OSError`` (naming the path); bad content raises ``error`` (one line, see the module
    docstring). ``context`` is passed to pydantic's validators."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{p}:1:1: YAML syntax error: not UTF-8 text ({exc.reason})") from None
    return parse_yaml_model(text, model, str(p), error, context)
