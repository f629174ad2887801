"""One way to load configuration: every YAML file of the project is read and reported here.

The site configuration (``prosumer_daemon.config``), the daemon configuration
(``runtime.daemon_config``), the twin (``simulation.twin.config``), the scenarios
(``simulation.scenario_config``), the identification mapping (``identification.mapping``), the
point maps (``adapters.points``) and the historian mapping (``adapters.historian_sql.mapping``)
each turn one YAML file into pydantic models built on :class:`StrictModel` and report every
problem at once, in one format::

    <file>: N problems in the <subject>:
      <yaml.path[i].key> (line N): <message> (got <value>)

``ConfigError.problems`` holds the pairs ``("<yaml.path> (line N)", "<message> (got <value>)")``;
a document that did not come from a file (``parse_*`` of a dict) has no line numbers. YAML keys
that appear twice in one mapping are refused (YAML would silently keep the last one).

* ``StrictModel``: the one base of every schema model (unknown keys refused, immutable);
* ``read_yaml`` (file → ``YamlDocument``: data, node tree, source; a missing or unreadable file
  and a syntax error are a ``ConfigError``), ``document`` (an already-loaded mapping),
  ``validate`` (duplicate keys, the pydantic model, then the caller's cross-section checks, all
  in one report), ``load`` (both); ``Problem`` (YAML location, message, offending value);
* ``ColonStringLoader``: a ``yaml.SafeLoader`` that keeps ``20:00`` and date-times as text;
  ``compose_and_load`` (node tree for line numbers + data), ``syntax_error`` and
  ``duplicate_keys``;
* ``yaml_path`` (pydantic ``loc`` → ``rooms[1].model.a``), ``line_of`` (its line in the
  ``yaml.compose`` tree), ``located`` (both together);
* ``pydantic_problems`` / ``pydantic_message`` / ``unknown_key_message`` (the "did you mean …?;
  allowed: …" hint), ``raw_at``, ``short_repr`` and ``config_error`` (the report);
* value parsers for pydantic validators: ``require``, ``parse_clock`` ("HH:MM"),
  ``parse_local_datetime`` (naive local date-time) and ``check_timezone``.

A base-layer module: it imports no other ``prosumer_daemon`` module but ``errors`` (the adapters
use it too). It reads the one file ``read_yaml`` is given and nothing else.
"""

from __future__ import annotations

import difflib
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import date, datetime
from pathlib import Path
from typing import Any, TypeVar
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, ValidationError

from prosumer_daemon.errors import ConfigError

Loc = tuple[str | int, ...]
M = TypeVar("M", bound=BaseModel)

_STR_TAG = "tag:yaml.org,2002:str"
_MERGE_TAG = "tag:yaml.org,2002:merge"

# ---------------------------------------------------------------------------------------------
# The strict base model


class StrictModel(BaseModel):
    """Base of every configuration schema model: unknown keys are errors, instances immutable.

    A model that needs more adds it in one line, e.g. ``model_config =
    ConfigDict(coerce_numbers_to_str=True)``; pydantic merges that with this configuration.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)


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

    ``loader`` must be ``yaml.SafeLoader`` or a subclass.
    """
    root = yaml.compose(text, Loader=loader)
    data = yaml.load(text, Loader=loader)  # noqa: S506 — a SafeLoader (subclass): safe
    return root, data


def syntax_error(
    source: str, err: yaml.YAMLError, *, column: bool = True,
    redact: Callable[[str], str] | None = None,
) -> ConfigError:
    """``<source> (line N[, column C]): YAML syntax error: <problem>`` as a ``ConfigError``."""
    mark = getattr(err, "problem_mark", None)
    if mark is None:
        where = source
    elif column:
        where = f"{source} (line {mark.line + 1}, column {mark.column + 1})"
    else:
        where = f"{source} (line {mark.line + 1})"
    message = f"YAML syntax error: {getattr(err, 'problem', None) or err}"
    if redact is not None:
        message = redact(message)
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


def _unwrap(tp: Any) -> Any:
    """``Annotated[X, …]`` → X and ``X | None`` → X (the first non-None branch of a union)."""
    while True:
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if origin is typing.Annotated:
            tp = args[0]
        elif origin in (typing.Union, types.UnionType):
            tp = next(a for a in args if a is not type(None))
        else:
            return tp


def _model_fields(tp: Any) -> dict[str, Any] | None:
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return {f.alias or name: f for name, f in tp.model_fields.items()}
    return None


def allowed_keys(model: type[BaseModel], loc: Loc) -> list[str] | None:
    """The keys ``model`` allows in the mapping that contains ``loc[-1]`` (None if unknown)."""
    tp: Any = model
    for part in loc[:-1]:
        tp = _unwrap(tp)
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if origin is dict and args:
            tp = args[1]  # part is a key of the user's mapping (a point name, a room, …)
        elif origin in (list, tuple) and args and isinstance(part, int):
            tp = args[0]
        elif (fields := _model_fields(tp)) is not None and part in fields:
            tp = fields[part].annotation
        else:
            return None
    fields = _model_fields(_unwrap(tp))
    return None if fields is None else list(fields)


def unknown_key_message(model: type[BaseModel], loc: Loc) -> str:
    """``unknown key (did you mean x?); allowed: x, y`` (just ``unknown key`` if unknown)."""
    message = "unknown key"
    allowed = allowed_keys(model, loc)
    if allowed:
        close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        message += f" (did you mean {close[0]}?)" if close else ""
        message += "; allowed: " + ", ".join(allowed)
    return message


def pydantic_message(err: dict, model: type[BaseModel], loc: Loc | None = None) -> str:
    """The operator's message for one entry of ``ValidationError.errors()`` (at ``loc``, by
    default the entry's own)."""
    kind = err["type"]
    if kind == "missing":
        return "required key is missing"
    if kind == "extra_forbidden":
        return unknown_key_message(model, tuple(err["loc"]) if loc is None else loc)
    return err["msg"].removeprefix("Value error, ")


def raw_at(data: Any, loc: Loc) -> tuple[bool, Any]:
    """``(True, value)`` at ``loc`` as the user wrote it, ``(False, None)`` if it is not there."""
    for part in loc:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return False, None
    return True, data


def _cut(text: str, limit: int = 80, ellipsis: str = "...") -> str:
    return text if len(text) <= limit else text[: limit - len(ellipsis)] + ellipsis


def short_repr(value: Any, limit: int = 80, ellipsis: str = "...") -> str:
    """``repr(value)`` cut to ``limit`` characters (the last ones being ``ellipsis``)."""
    return _cut(repr(value), limit, ellipsis)


def config_error(source: str, subject: str, entries: list[tuple[str, str]]) -> ConfigError:
    """``<source>: N problems in the <subject>:`` then one ``  <where>: <message>`` line each."""
    n = len(entries)
    count = f"{n} problem" + ("s" if n != 1 else "")
    text = f"{source}: {count} in the {subject}:\n" + "\n".join(
        f"  {w}: {m}" for w, m in entries
    )
    return ConfigError(text, entries)


# ---------------------------------------------------------------------------------------------
# Documents, problems and the one validation path


class _NoValue:
    def __repr__(self) -> str:
        return "NO_VALUE"


NO_VALUE: Any = _NoValue()  # a Problem without an offending value to show


@dataclass(frozen=True)
class Problem:
    """One problem: where (a YAML location), what, and the offending value (``NO_VALUE``: none).

    Reported as ``<yaml.path> (line N): <message> (got <value>)``; a mapping value is not shown
    (the location already names it).
    """

    loc: Loc
    message: str
    value: Any = NO_VALUE


@dataclass(frozen=True)
class YamlDocument:
    """One configuration document: its data, where it came from, and (from a file) its node tree.

    ``redact`` hides secrets in every value and message shown (the historian mapping's URLs).
    """

    source: str
    data: Any
    root: yaml.Node | None = None
    redact: Callable[[str], str] | None = field(default=None, compare=False)

    def at(self, loc: Loc, message: str, fallback: Any = NO_VALUE) -> Problem:
        """A problem whose value is the one written at ``loc`` (``fallback`` if there is none)."""
        found, value = raw_at(self.data, loc)
        return Problem(loc, message, value if found else fallback)

    def entry(self, problem: Problem) -> tuple[str, str]:
        """``("<yaml.path> (line N)", "<message> (got <value>)")``."""
        hide = self.redact or (lambda text: text)
        text = hide(problem.message)
        value = problem.value
        if value is not NO_VALUE and not isinstance(value, dict):
            shown = repr(value.isoformat() if isinstance(value, date) else value)
            text += f" (got {_cut(hide(shown))})"  # hidden before it is cut: no half secrets
        return located(problem.loc, self.root), text

    def error(self, subject: str, problems: list[Problem]) -> ConfigError:
        """Every problem (each once, in order) as one ``ConfigError``."""
        entries = list(dict.fromkeys(self.entry(p) for p in problems))
        return config_error(self.source, subject, entries)


def document(
    data: Any, source: str = "<dict>", *, redact: Callable[[str], str] | None = None
) -> YamlDocument:
    """An already-loaded mapping as a document (problems are reported without line numbers)."""
    return YamlDocument(source, data, None, redact)


def read_yaml(
    path: str | Path, *, redact: Callable[[str], str] | None = None,
    loader: type[yaml.SafeLoader] = ColonStringLoader,
) -> YamlDocument:
    """Read and parse one YAML file; ``ConfigError`` if it is missing, unreadable or not YAML.

    The document keeps the node tree, so that every later problem names its line.
    """
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{source}: file not found", [(source, "file not found")]) from None
    except (OSError, UnicodeDecodeError) as err:
        message = f"cannot read: {err}"
        if redact is not None:
            message = redact(message)
        raise ConfigError(f"{source}: {message}", [(source, message)]) from err
    try:
        root, data = compose_and_load(text, loader)
    except yaml.YAMLError as err:
        raise syntax_error(source, err, redact=redact) from err
    return YamlDocument(source, data, root, redact)


# Labels pydantic puts into ``loc`` for the branches of a union and for validator functions.
_LABELS = frozenset(("str", "int", "float", "bool", "list", "dict", "tuple", "set", "none",
                     "date", "datetime", "lax-or-strict", "json-or-python", "nullable"))


def _is_label(part: str | int) -> bool:
    return isinstance(part, str) and (
        "[" in part or part in _LABELS or part.startswith(("function-", "tagged-union")))


def _user_loc(loc: tuple, data: Any) -> tuple[Loc, bool]:
    """``loc`` without pydantic's labels (walked along the data), and whether any was dropped.

    A part the data has no key or index for is a label when it looks like one (``float``,
    ``dict[str,float]``, ``function-after[…]``) or when a text part follows (nothing follows a
    missing key); else it is the missing key itself.
    """
    out: list[str | int] = []
    node, dropped = data, False
    for i, part in enumerate(loc):
        found = isinstance(node, dict | list)
        if found:
            try:
                node = node[part]
            except (KeyError, IndexError, TypeError):
                found = False
        if found:
            out.append(part)
        elif _is_label(part) or (isinstance(part, str) and i < len(loc) - 1):
            dropped = True
        else:
            out.append(part)
            node = None
    return tuple(out), dropped


def _join(messages: list[str]) -> str:
    """One message for the branches of a union ("Input should be a valid number or list")."""
    head = "Input should be "
    if len(messages) > 1 and all(m.startswith(head) for m in messages):
        return head + " or ".join(m.removeprefix(head) for m in messages)
    return "; ".join(dict.fromkeys(messages))


def pydantic_problems(err: ValidationError, model: type[BaseModel], data: Any) -> list[Problem]:
    """Every entry of ``err`` as a ``Problem`` at the user's YAML location.

    A union (``number | mapping``) reports every branch: the branches' entries are merged into one
    message at one location, and dropped where another entry is more specific.
    """
    items: list[tuple[Loc, str, Any, bool]] = []
    for e in err.errors():
        loc, from_union = _user_loc(tuple(e["loc"]), data)
        value = NO_VALUE if e["type"] == "missing" else e.get("input")
        items.append((loc, pydantic_message(e, model, loc), value, from_union))
    locs = [loc for loc, *_ in items]
    order: list[Loc | int] = []
    merged: dict[Loc | int, tuple[list[str], Any]] = {}
    for i, (loc, message, value, from_union) in enumerate(items):
        if from_union and any(len(o) > len(loc) and o[: len(loc)] == loc for o in locs):
            continue  # a more specific entry says it better
        key: Loc | int = loc if from_union else i
        if key not in merged:
            order.append(key)
            merged[key] = ([], value)
        merged[key][0].append(message)
    return [Problem(items[k][0] if isinstance(k, int) else k, _join(merged[k][0]), merged[k][1])
            for k in order]


def duplicate_problems(root: yaml.Node | None) -> list[Problem]:
    """Every key written twice in one mapping of the node tree, as a ``Problem``."""
    return [Problem(loc, message) for loc, message in duplicate_keys(root)]


def validate(
    doc: YamlDocument,
    model: type[M],
    subject: str,
    *,
    problems: typing.Iterable[Problem] = (),
    checks: Callable[[M], list[Problem]] | None = None,
) -> M:
    """The document as ``model``, or one ``ConfigError`` that lists every problem.

    In order: keys written twice, ``problems`` the caller found first (e.g. secrets), what
    pydantic finds, and, when the model is valid, ``checks(instance)`` (the checks that span
    sections). An empty document and a top level that is no mapping are problems too.
    """
    found = [*duplicate_problems(doc.root), *problems]
    if doc.data is None:
        raise ConfigError(f"{doc.source}: the {subject} is empty", [(doc.source, "empty")])
    if not isinstance(doc.data, dict):
        found.append(Problem((), "must be a mapping of keys to values", doc.data))
        raise doc.error(subject, found)
    instance = None
    cause: ValidationError | None = None
    try:
        instance = model.model_validate(doc.data)
    except ValidationError as err:
        cause = err
        found += pydantic_problems(err, model, doc.data)
    if instance is not None and checks is not None:
        found += checks(instance)
    if found:
        raise doc.error(subject, found) from cause
    return instance


def load(path: str | Path, model: type[M], subject: str) -> tuple[YamlDocument, M]:
    """``read_yaml`` then ``validate``: the document (to locate later problems) and its model."""
    doc = read_yaml(path)
    return doc, validate(doc, model, subject)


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
