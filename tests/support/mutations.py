"""Hypothesis strategies shared by the fuzz tests: hostile values and structural mutations.

``mutate(draw, doc)`` takes a JSON/YAML-like document (dicts, lists, scalars), picks one path in
it and deletes the key, replaces the value with a hostile one, or adds an unknown key. Applied a
few times in a row, it turns a valid example file into the kind of input an operator (or an
attacker) might produce.
"""

from __future__ import annotations

import copy
import math
from typing import Any

from hypothesis import strategies as st

# numbers at and beyond the edges: NaN/inf (as floats and as the strings YAML/JSON might carry),
# huge and tiny magnitudes, integers beyond 64 bits, negative zero
EXTREME_NUMBERS = st.sampled_from([
    0, -0.0, 1, -1, 1e-308, 5e-324, 1e308, -1e308, 1.7976931348623157e308, 2**63, -(2**63),
    2**64 + 1, 10**30, -(10**30), 65535, 65536, -65537, 4294967296, math.nan, math.inf, -math.inf,
])
NAN_INF_STRINGS = st.sampled_from([
    "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "-Infinity", ".inf", "-.inf", ".nan",
    "1e999", "-1e999", "0x10", "1_000", " 1", "1,5", "", " ", "null", "~", "true", "no",
])
TEXT = st.text(min_size=0, max_size=40)  # random unicode, incl. surrogates-free controls
SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
    EXTREME_NUMBERS, NAN_INF_STRINGS, TEXT,
)
HOSTILE = st.one_of(
    SCALARS,
    st.lists(SCALARS, max_size=4),
    st.dictionaries(TEXT, SCALARS, max_size=3),
    st.just([]), st.just({}), st.just([[[[]]]]),
)


def paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (tuple of keys / indices) in ``doc``, the root excluded."""
    out: list[tuple] = []
    if isinstance(doc, dict):
        items = list(doc.items())
    elif isinstance(doc, list):
        items = list(enumerate(doc))
    else:
        return out
    for key, value in items:
        p = (*prefix, key)
        out.append(p)
        out += paths(value, p)
    return out


def _parent(doc: Any, path: tuple) -> Any:
    for key in path[:-1]:
        doc = doc[key]
    return doc


def mutate_once(draw, doc: Any) -> Any:
    """One mutation of ``doc`` (a deep copy is changed and returned)."""
    doc = copy.deepcopy(doc)
    all_paths = paths(doc)
    if not all_paths:
        return draw(HOSTILE)
    path = draw(st.sampled_from(all_paths))
    parent, key = _parent(doc, path), path[-1]
    op = draw(st.sampled_from(["delete", "replace", "replace", "extreme", "add_key",
                               "duplicate", "stringify"]))
    if op == "delete":
        del parent[key]
    elif op == "replace":
        parent[key] = draw(HOSTILE)
    elif op == "extreme":
        parent[key] = draw(st.one_of(EXTREME_NUMBERS, NAN_INF_STRINGS))
    elif op == "add_key" and isinstance(parent, dict):
        parent[draw(TEXT)] = draw(SCALARS)
    elif op == "duplicate" and isinstance(parent, list):
        parent.append(copy.deepcopy(parent[key]))
    elif op == "stringify":
        parent[key] = str(parent[key])
    else:
        parent[key] = draw(SCALARS)
    return doc


@st.composite
def mutated(draw, doc: Any, max_mutations: int = 4) -> Any:
    """``doc`` after 1..max_mutations random mutations."""
    for _ in range(draw(st.integers(1, max_mutations))):
        doc = mutate_once(draw, doc)
    return doc


@st.composite
def broken_text(draw, text: str) -> str:
    """``text`` with a few characters deleted, inserted or replaced, or a slice cut out."""
    for _ in range(draw(st.integers(1, 4))):
        if not text:
            break
        i = draw(st.integers(0, len(text) - 1))
        op = draw(st.sampled_from(["delete", "insert", "replace", "truncate", "swap_lines"]))
        if op == "delete":
            text = text[:i] + text[i + draw(st.integers(1, 20)):]
        elif op == "insert":
            text = text[:i] + draw(st.sampled_from(
                [":", "-", "[", "{", "&x", "*x", "!!python/object:os.system", "\t", "'", "\"",
                 "\n  ", "\x00", "\ufeff", "é", "💥"]) | st.text(max_size=5)) + text[i:]
        elif op == "replace":
            text = text[:i] + draw(st.characters()) + text[i + 1:]
        elif op == "truncate":
            text = text[:i]
        else:
            lines = text.splitlines(keepends=True)
            j, k = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            lines[j], lines[k] = lines[k], lines[j]
            text = "".join(lines)
    return text
