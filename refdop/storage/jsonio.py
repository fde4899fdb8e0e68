"""JSON read back from refdop's own files, with bounds: a hostile or damaged file is one line.

    loads(text, where)        a JSON value; RefdopError naming `where` on anything outside:
                              nesting deeper than MAX_DEPTH, an integer of more than
                              MAX_INT_DIGITS digits, a number that overflows to inf, NaN or
                              Infinity (not JSON), a duplicate key. Text that is not JSON at
                              all raises NotJSON (a RefdopError), which a reader of a line
                              torn by a kill may tell apart.
    decode(data, where)       bytes as UTF-8 text, or one line naming the first bad byte
    dumps(value)              the canonical text refdop writes: sorted keys, no NaN

Python's own parser would raise RecursionError on a line of 100,000 nested arrays, and
ValueError on an integer of 5,000 digits: the bounds turn both into the one line.
"""

from __future__ import annotations

import json
import math
import re

from refdop.errors import RefdopError

MAX_DEPTH = 32         # refdop's files nest at most 4 levels
MAX_INT_DIGITS = 20    # 2**63 has 19 digits
MAX_NUMBER_CHARS = 40  # a float refdop writes has at most 24

_STRINGS = re.compile(r'"(?:[^"\\]|\\.)*"')
_BRACKETS = re.compile(r"[\[\]{}]")


class NotJSON(RefdopError):
    """Text that does not parse as JSON (e.g. a line a kill cut short)."""


class _Bad(ValueError):
    pass


def _int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _Bad(f"an integer of {len(text.lstrip('-'))} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _float(text: str) -> float:
    if len(text) > MAX_NUMBER_CHARS:
        raise _Bad(f"a number of {len(text)} characters (at most {MAX_NUMBER_CHARS})")
    v = float(text)
    if not math.isfinite(v):
        raise _Bad(f"the number {text} is out of range")
    return v


def _constant(name: str):
    raise _Bad(f"{name} is not a number JSON allows")


def _object(pairs: list) -> dict:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set = set()
        dup = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise _Bad(f"the key {dup!r} appears twice in one object")
    return out


def depth(text: str, limit: int = MAX_DEPTH) -> int:
    """How deep arrays and objects nest in `text` (strings skipped); stops past `limit`."""
    level = deepest = 0
    for b in _BRACKETS.findall(_STRINGS.sub('""', text)):
        level += 1 if b in "[{" else -1
        if level > deepest:
            deepest = level
            if deepest > limit:
                break
    return deepest


def loads(text: str, where: str):
    """Parse `text` with the module's bounds; `where` (e.g. 'path:line') opens the error."""
    if depth(text) > MAX_DEPTH:
        raise RefdopError(f"{where}: nested deeper than {MAX_DEPTH} levels, which no refdop "
                          "file is; move the file away or choose another --out")
    try:
        return json.loads(text, parse_int=_int, parse_float=_float, parse_constant=_constant,
                          object_pairs_hook=_object)
    except _Bad as e:
        raise RefdopError(f"{where}: {e}; move the file away or choose another --out") from None
    except json.JSONDecodeError as e:
        raise NotJSON(f"{where}: not JSON ({e.msg} at column {e.colno}); move the file away "
                      "or choose another --out") from None
    except RecursionError:  # below MAX_DEPTH this cannot happen; kept as the last guard
        raise RefdopError(f"{where}: nested too deep to read") from None


def decode(data: bytes, where: str) -> str:
    """UTF-8 text of `data`, or one line naming where the first bad byte is."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise RefdopError(f"{where}:{line}: not UTF-8 text (byte {e.start} of the file); "
                          "move it away or choose another --out") from None


def dumps(value, indent: int | None = None) -> str:
    """The text refdop writes: sorted keys, no NaN or Infinity (ValueError if present)."""
    return json.dumps(value, sort_keys=True, allow_nan=False, indent=indent)
