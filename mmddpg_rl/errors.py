"""One exception type for input the library cannot work with.

The recipes catch it and print its message alone (no traceback), so every message must name
the offending key, its value and what is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any


class ConfigError(ValueError):
    """A configuration or argument value that cannot work."""


def bad_value(key: str, value, allowed: str) -> ConfigError:
    return ConfigError(f"{key}={value!r} is not allowed: {allowed}")


def check_number(key: str, value: Any, expected: str, ok: Callable[[Any], bool], *,
                 integer: bool = False) -> None:
    """``value`` must be a finite number (an integer with ``integer``) for which ``ok`` holds;
    else ``ConfigError`` saying ``key`` must be ``expected``."""
    good = (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and (not integer or float(value).is_integer()))
    if not good or not ok(value):
        raise bad_value(key, value, expected)


def check_positive(key: str, value: Any, *, integer: bool = False) -> None:
    """``value`` must be a finite number > 0 (an integer > 0 with ``integer``)."""
    kind = "an integer" if integer else "a finite number"
    check_number(key, value, f"{kind} > 0", lambda v: v > 0, integer=integer)


@dataclass(frozen=True)
class Rule:
    """What a number argument may be: ``allowed`` says it (in the error), ``ok`` tests it.

    A loss declares the rules of its arguments once (``ARGS``) and checks them in its
    constructor; the algorithm's config checks its keys against the same rules, so a
    value is refused by the same rule, in the same words, either way in."""

    allowed: str
    ok: Callable[[Any], bool]
    integer: bool = False


def check_args(rules: Mapping[str, Rule], values: Mapping[str, Any], prefix: str = "") -> None:
    """Each of ``values`` against its rule; the error names ``prefix + name``."""
    for name, value in values.items():
        rule = rules[name]
        check_number(prefix + name, value, rule.allowed, rule.ok, integer=rule.integer)


class RunFailed(RuntimeError):
    """A run that had to stop (diverged, ...): the recipes print the one-line message and
    exit non-zero; the MLflow run is marked FAILED."""


class TrainingDiverged(RunFailed):
    """A loss or a network parameter became NaN or infinite.

    ``seeds``: indices of the diverged seeds among those trained together (``[0]`` alone).
    """

    def __init__(self, message: str, seeds: list[int]):
        super().__init__(message)
        self.seeds = seeds


class Terminated(KeyboardInterrupt):
    """SIGTERM (``timeout``, ``docker stop``, a cluster's preemption): the run is marked
    KILLED after a last checkpoint where one could be taken."""

    exit_code = 128 + 15
