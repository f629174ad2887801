"""The DSO messages on the wire: the safe parser (``parse_message``) and the JSON Schema of every
message (``message_schema``, ``export_schema``) for the models of ``messages``. Pure."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, TypeAdapter, ValidationError

from prosumer_daemon.errors import InputError
from prosumer_daemon.flex import messages
from prosumer_daemon.flex.messages import (
    MAX_MESSAGE_BYTES,
    SCHEMA_PATH,
    SCHEMA_VERSION,
    FlexActivationStatus,
    FlexDeliveryReport,
    FlexEnvelope,
    FlexRequest,
    FlexRequestResponse,
    FlexRequestRevocation,
)

# ---------------------------------------------------------------------------------------------
# Parsing and schema

MESSAGE_TYPES = (FlexEnvelope, FlexRequest, FlexRequestResponse, FlexRequestRevocation,
                 FlexActivationStatus, FlexDeliveryReport)
Message = Annotated[
    FlexEnvelope | FlexRequest | FlexRequestResponse | FlexRequestRevocation
    | FlexActivationStatus | FlexDeliveryReport,
    Field(discriminator="type"),
]
_ADAPTER: TypeAdapter[Message] = TypeAdapter(Message)


def parse_message(raw: bytes | str | dict, *, max_bytes: int = MAX_MESSAGE_BYTES) -> Message:
    """The model for one JSON message, chosen by its ``type``; InputError names any problem.

    Parsing is strict (no coercion of "2.0" to a number or of numbers to times); NaN/Infinity
    literals, missing ``type``/``schema_version``, unknown keys and inconsistent arrays are
    rejected. Only :class:`InputError` leaves this function.
    """
    try:
        if isinstance(raw, dict):
            text = json.dumps(raw, allow_nan=False)
        elif isinstance(raw, bytes | bytearray | str):
            if len(raw) > max_bytes:
                raise InputError(f"message of {len(raw)} bytes exceeds the limit of {max_bytes}")
            # a UTF-8 byte-order mark (Windows editors write one) is not part of the JSON
            text = (raw.decode("utf-8-sig") if isinstance(raw, bytes | bytearray)
                    else raw.removeprefix("\ufeff"))
        else:
            raise InputError(f"cannot parse a message from {type(raw).__name__}")
        data = json.loads(text, parse_constant=_reject_constant)
    except InputError:
        raise
    except (ValueError, TypeError, RecursionError) as err:  # JSONDecodeError, UnicodeDecodeError
        raise InputError(f"message is not valid JSON: {err}") from err
    if not isinstance(data, dict):
        raise InputError(f"message must be a JSON object, got {type(data).__name__}")
    kind = data.get("type")
    if kind is None:
        raise InputError("message has no 'type' field; expected one of "
                         f"{[m.__name__ for m in MESSAGE_TYPES]}")
    if "schema_version" not in data:
        raise InputError(f"{kind}: message has no 'schema_version' (expected {SCHEMA_VERSION!r})")
    try:
        return _ADAPTER.validate_json(text, strict=True)
    except ValidationError as err:
        raise InputError(describe_error(err)) from err
    except (ValueError, TypeError, RecursionError, OverflowError) as err:  # never crash a
        raise InputError(f"{kind}: unusable message: {err}") from err       # channel


def describe_error(err: ValidationError, limit: int = 10) -> str:
    """One line per problem: ``Model.field.path: message (got value)``."""
    problems = err.errors(include_url=False)
    lines = []
    for e in problems[:limit]:
        loc = ".".join(str(x) for x in e["loc"]) or "message"
        lines.append(f"{loc}: {e['msg']} (got {_short(e.get('input'))})")
    if len(problems) > limit:
        lines.append(f"… and {len(problems) - limit} more")
    return "; ".join(lines)


def message_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of every message, discriminated by ``type``."""
    schema = _ADAPTER.json_schema()
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"urn:prosumer-daemon:flex-messages:{SCHEMA_VERSION}",
        "title": f"prosumer-daemon flexibility messages v{SCHEMA_VERSION}",
        "description": (messages.__doc__ or "").strip().split("\n\n")[0],
        **schema,
    }


def schema_text() -> str:
    return json.dumps(message_schema(), indent=2, ensure_ascii=False) + "\n"


def export_schema(path: Path | str = SCHEMA_PATH) -> Path:
    """Write the JSON Schema of every message to ``path`` and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(schema_text(), encoding="utf-8")
    return path


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a finite number")


def _short(value: Any, width: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= width else text[: width - 1] + "…"


if __name__ == "__main__":
    print(export_schema())
