"""Range checks of config fields: one line in each config dataclass's ``__post_init__``.

A rule is the text written into the field's docstring (so ``--help`` shows it): ``> 0``,
``>= 1``, ``<= 1``, ``in [0, 1]``, ``in (0, 1]``, ``finite``, with ``or inf`` appended
where infinity is a documented setting. NaN is refused by every rule, infinity by every
rule without ``or inf``. A tuple is checked element by element; None passes (a field's
"not given").

Examples
--------
>>> from dataclasses import dataclass
>>> @dataclass
... class Knobs:
...     tol: float = 0.1
...     def __post_init__(self) -> None:
...         check_ranges(self, {"tol": "> 0"})
>>> Knobs(tol=-1)
Traceback (most recent call last):
...
re0.checks.RangeError: tol = -1: must be > 0
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable
from typing import Any

_BOUND = re.compile(r"^(>=|<=|>|<)\s*(\S+)$")
_INTERVAL = re.compile(r"^in\s*([\[(])\s*(\S+?)\s*,\s*(\S+?)\s*([\])])$")


class RangeError(ValueError):
    """A config field outside its range; ``field`` names it (``RunConfig.from_dict``
    prefixes its section: ``config merge.k_mask = 2.0: must be in [0, 1]``)."""

    def __init__(self, field: str, value: Any, rule: str) -> None:
        super().__init__(f"{field} = {value!r}: must be {rule}")
        self.field = field
        self.value = value
        self.rule = rule


@functools.cache
def _test(rule: str) -> Callable[[float], bool]:
    """The predicate of one rule (parsed once)."""
    text, allow_inf = rule.strip(), False
    if text.endswith(" or inf"):
        text, allow_inf = text[: -len(" or inf")].strip(), True

    def finite(ok: Callable[[float], bool]) -> Callable[[float], bool]:
        return lambda v: (allow_inf and v == math.inf) or (math.isfinite(v) and ok(v))

    if text == "finite":
        return finite(lambda v: True)
    if m := _BOUND.match(text):
        op, bound = m.group(1), float(m.group(2))
        compare: dict[str, Callable[[float], bool]] = {
            ">": lambda v: v > bound,
            ">=": lambda v: v >= bound,
            "<": lambda v: v < bound,
            "<=": lambda v: v <= bound,
        }
        return finite(compare[op])
    if m := _INTERVAL.match(text):
        left, low, high, right = m.group(1), float(m.group(2)), float(m.group(3)), m.group(4)

        def inside(v: float) -> bool:
            above = v >= low if left == "[" else v > low
            below = v <= high if right == "]" else v < high
            return above and below

        return finite(inside)
    raise ValueError(f"unknown range rule {rule!r}")


def check_range(field: str, value: Any, rule: str) -> None:
    """Raise :class:`RangeError` unless ``value`` (a number, a tuple of numbers or None)
    satisfies ``rule``; TypeError for a value that is no number."""
    if value is None:
        return
    if isinstance(value, tuple | list):
        for item in value:
            if item is not None and not _number_ok(field, item, rule):
                raise RangeError(field, tuple(value), f"{rule} (each)")
        return
    if not _number_ok(field, value, rule):
        raise RangeError(field, value, rule)


def _number_ok(field: str, value: Any, rule: str) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{field} = {value!r}: not a number")
    try:
        return _test(rule)(float(value))
    except OverflowError:  # an int beyond float's range: outside any finite bound
        return False


def check_ranges(obj: Any, rules: dict[str, str]) -> None:
    """:func:`check_range` for each ``{field name: rule}`` of a config object."""
    for name, rule in rules.items():
        check_range(name, getattr(obj, name), rule)
