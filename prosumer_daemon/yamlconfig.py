"""Shared machinery of the YAML configuration files: loading, locating and reporting problems.

The site configuration (``prosumer_daemon.config``), the twin (``simulation.twin.config``), the
point maps (``adapters.points``) and the historian mapping (``adapters.historian_sql.mapping``)
each turn one YAML text into pydantic models and report every problem at once as
``<yaml.path[i].key> (line N): <message> (got <value>)``. This module holds what they share:

* ``ColonStringLoader``: a ``yaml.SafeLoader`` that keeps ``20:00`` and date-times as text;
  ``compose_and_load`` (node tree for line numbers + data), ``syntax_error`` and
  ``duplicate_keys`` (YAML silently keeps the last of two equal keys);
* ``yaml_path`` (pydantic ``loc`` → ``rooms[1].model.a``), ``line_of`` (its line in the
  ``yaml.compose`` tree), ``located`` (both together);
* ``pydantic_message`` / ``unknown_key_message`` (the "did you mean …?; allowed: …" hint),
  ``raw_at``, ``short_repr`` and ``config_error`` (the ``N problems in the …`` report);
* value parsers for pydantic validators: ``require``, ``parse_clock`` ("HH:MM"),
  ``parse_local_datetime`` (naive local date-time) and ``check_timezone``.

Pure: it parses the text it is given and reads no files; callers do the reading.
"""

from __future__ import annotations

import difflib
import types
import typing
from datetime import date, datetime
from typing import Any
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import yaml
from pydantic import AfterValidator, BaseModel

from prosumer_daemon.errors import ConfigError

Loc = tuple[str | int, ...]

_STR_TAG = "tag:yaml.org,2002:str"
_MERGE_TAG = "tag:yaml.org,2002:merge"

# ---------------------------------------------------------------------------------------------
# Loading


class ColonStringLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that keeps plain scalars with a colon as strings.

    YAML 1.1 reads an unquoted ``20:00`` as the base-60 integer 1200 (but ``08:00`` as a string)
    and ``2021-12-24T00:00:00`` as a datetime; an operator means the text in both cases.
    """

    _AS_STRING = frozenset(
        ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float", "tag:yaml.org,2002:timestamp")
    )

    def resolve(self, kind, value, implicit):
        tag = super().resolve(kind, value, implicit)
        if kind is yaml.ScalarNode and implicit[0] and ":" in value and tag in self._AS_STRING:
            return _STR_TAG
        return tag


def compose_and_load(
    text: str, loader: type[yaml.SafeLoader] = ColonStringLoader
) -> tuple[yaml.Node | None, Any]:
    """The node tree (for line numbers) and the data of ``text``; raises ``yaml.YAMLError``.

    ``loader`` must be ``yaml.SafeLoader`` or a subclass (the point maps use the plain one).
    """
    root = yaml.compose(text, Loader=loader)
    data = yaml.load(text, Loader=loader)  # noqa: S506 — a SafeLoader (subclass): safe
    return root, data


def syntax_error(source: str, err: yaml.YAMLError, *, column: bool = True) -> ConfigError:
    """``<source> (line N[, column C]): YAML syntax error: <problem>`` as a ``ConfigError``."""
    mark = getattr(err, "problem_mark", None)
    if mark is None:
        where = source
    elif column:
        where = f"{source} (line {mark.line + 1}, column {mark.column + 1})"
    else:
        where = f"{source} (line {mark.line + 1})"
    message = f"YAML syntax error: {getattr(err, 'problem', None) or err}"
    return ConfigError(f"{where}: {message}", [(where, message)])


def duplicate_keys(node: yaml.Node | None, loc: Loc = ()) -> list[tuple[Loc, str]]:
    """Every key that appears twice in one mapping, as ``(loc, message)``."""
    problems: list[tuple[Loc, str]] = []
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode) and key.tag != _MERGE_TAG:
                if key.value in seen:
                    msg = f"duplicate key (first on line {seen[key.value]}); the last one would win"
                    problems.append(((*loc, key.value), msg))
                seen.setdefault(key.value, key.start_mark.line + 1)
                problems += duplicate_keys(value, (*loc, key.value))
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            problems += duplicate_keys(item, (*loc, i))
    return problems


# ---------------------------------------------------------------------------------------------
# Where a problem is: YAML path and line


def yaml_path(loc: Loc) -> str:
    """('rooms', 1, 'model', 'a') → 'rooms[1].model.a'."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _mapping_items(node: yaml.MappingNode, merges: bool) -> list[tuple[yaml.Node, yaml.Node]]:
    """Key/value node pairs of a mapping, with those merged in by ``<<: *anchor`` if ``merges``."""
    if not merges:
        return list(node.value)
    items = []
    for key, value in node.value:
        if key.tag == _MERGE_TAG:
            merged = value.value if isinstance(value, yaml.SequenceNode) else [value]
            for m in merged:
                if isinstance(m, yaml.MappingNode):
                    items.extend(_mapping_items(m, merges))
        else:
            items.append((key, value))
    return items


def line_of(root: yaml.Node | None, loc: Loc, *, merges: bool = True) -> int | None:
    """1-based line of the deepest node of ``loc`` found in the composed YAML tree.

    ``merges``: also look at keys merged in with ``<<: *anchor`` (else such a key is not found
    and the line of its mapping is reported).
    """
    if root is None:
        return None
    node, line = root, root.start_mark.line + 1
    for part in loc:
        if isinstance(node, yaml.MappingNode):
            found = [(k, v) for k, v in _mapping_items(node, merges) if k.value == str(part)]
            if not found:
                break
            key, node = found[-1]  # the last duplicate wins, as in yaml.safe_load
            line = key.start_mark.line + 1
        elif (
            isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value)
        ):
            node = node.value[part]
            line = node.start_mark.line + 1
        else:
            break
    return line


def located(loc: Loc, root: yaml.Node | None, *, merges: bool = True) -> str:
    """``rooms[1].model.a (line 12)`` (without the line if there is no tree or no match)."""
    line = line_of(root, loc, merges=merges)
    return yaml_path(loc) + (f" (line {line})" if line is not None else "")


# ---------------------------------------------------------------------------------------------
# What the problem is


def allowed_keys(model: type[BaseModel], loc: Loc) -> list[str] | None:
    """The keys ``model`` allows in the mapping that contains ``loc[-1]`` (None if unknown)."""
    tp: Any = model
    for part in loc[:-1]:
        if isinstance(part, int):
            continue  # list items: the list type was unwrapped with its field
        if not (isinstance(tp, type) and issubclass(tp, BaseModel)):
            return None
        fields = {f.alias or name: f for name, f in tp.model_fields.items()}
        if part not in fields:
            return None
        tp = fields[part].annotation
        while args := typing.get_args(tp):  # unwrap list[X] and X | None
            if typing.get_origin(tp) in (typing.Union, types.UnionType):
                tp = next(a for a in args if a is not type(None))
            elif typing.get_origin(tp) is list:
                tp = args[0]
            else:
                break
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [f.alias or name for name, f in tp.model_fields.items()]
    return None


def unknown_key_message(model: type[BaseModel], loc: Loc) -> str:
    """``unknown key (did you mean x?); allowed: x, y`` (just ``unknown key`` if unknown)."""
    message = "unknown key"
    allowed = allowed_keys(model, loc)
    if allowed:
        close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        message += f" (did you mean {close[0]}?)" if close else ""
        message += "; allowed: " + ", ".join(allowed)
    return message


def pydantic_message(err: dict, model: type[BaseModel]) -> str:
    """The operator's message for one entry of ``ValidationError.errors()``."""
    kind = err["type"]
    if kind == "missing":
        return "required key is missing"
    if kind == "extra_forbidden":
        return unknown_key_message(model, tuple(err["loc"]))
    return err["msg"].removeprefix("Value error, ")


def raw_at(data: Any, loc: Loc) -> tuple[bool, Any]:
    """``(True, value)`` at ``loc`` as the user wrote it, ``(False, None)`` if it is not there."""
    for part in loc:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return False, None
    return True, data


def short_repr(value: Any, limit: int = 80, ellipsis: str = "...") -> str:
    """``repr(value)`` cut to ``limit`` characters (the last ones being ``ellipsis``)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - len(ellipsis)] + ellipsis


def config_error(
    source: str, subject: str, entries: list[tuple[str, str]], *, exact_count: bool = True
) -> ConfigError:
    """``<source>: N problems in the <subject>:`` then one ``  <where>: <message>`` line each.

    ``exact_count=False`` writes ``N problem(s)`` (the point maps' wording).
    """
    n = len(entries)
    count = f"{n} problem" + ("s" if n != 1 else "") if exact_count else f"{n} problem(s)"
    text = f"{source}: {count} in the {subject}:\n" + "\n".join(
        f"  {w}: {m}" for w, m in entries
    )
    return ConfigError(text, entries)


# ---------------------------------------------------------------------------------------------
# Value parsers (for pydantic Before/AfterValidators)


def require(ok: typing.Callable[[Any], bool], message: str) -> AfterValidator:
    """A pydantic ``AfterValidator`` that raises ``ValueError(message)`` unless ``ok(value)``."""

    def check(value):
        if not ok(value):
            raise ValueError(message)
        return value

    return AfterValidator(check)


def parse_clock(value: Any, message: str, *, two_digit_hours: bool = True) -> int:
    """ "HH:MM" → minutes after local midnight; "24:00" (= 1440) is allowed as an end.

    ``two_digit_hours``: refuse more than two hour digits (``"007:00"``).
    """
    text = value.strip() if isinstance(value, str) else ""
    hh, sep, mm = text.partition(":")
    if not (sep and hh.isdigit() and mm.isdigit() and len(mm) == 2):
        raise ValueError(message)
    if two_digit_hours and len(hh) > 2:
        raise ValueError(message)
    minutes = int(hh) * 60 + int(mm)
    if int(mm) > 59 or minutes > 24 * 60:
        raise ValueError(message)
    return minutes


LOCAL_DATETIME_MESSAGE = 'must be a local date-time "YYYY-MM-DDTHH:MM" without a UTC offset'


def parse_local_datetime(
    value: Any, message: str = LOCAL_DATETIME_MESSAGE, *, accept_dates: bool = True
) -> datetime:
    """ISO local date-time without offset ("2021-12-24T00:00") → naive ``datetime``.

    ``accept_dates``: a ``date`` (YAML reads an unquoted ``2021-12-24`` as one) means midnight;
    else it is refused. A string holding just a date is midnight either way.
    """
    if isinstance(value, str):
        try:
            value = datetime.fromisoformat(value.strip())
        except ValueError:
            raise ValueError(message) from None
    if accept_dates and isinstance(value, date) and not isinstance(value, datetime):
        value = datetime(value.year, value.month, value.day)
    if not isinstance(value, datetime) or value.tzinfo is not None:
        raise ValueError(message)
    return value


def check_timezone(value: str) -> str:
    """``value`` if it is an IANA time zone name, else ``ValueError``."""
    try:
        ZoneInfo(value)
    except (ZoneInfoNotFoundError, ValueError, OSError):  # OSError: e.g. "Europe" is a folder
        raise ValueError("unknown time zone; use an IANA name such as Europe/Zurich") from None
    return value
