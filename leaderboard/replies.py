"""What a sandboxed policy answers, checked defensively before the scorer uses it.

A reply is JSON of at most :data:`MAX_MESSAGE` bytes, nested at most :data:`MAX_DEPTH` deep, with
integers of at most :data:`MAX_INT_DIGITS` digits and bounded strings and sizes (:func:`parse_reply`);
each action in it becomes what the env takes, or a ``bad-action`` :class:`~leaderboard.reasons.ScoringError`
(:func:`to_action`).
"""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np

from leaderboard.reasons import ScoringError

MAX_MESSAGE = 1 << 20  # bytes of one reply
MAX_DEPTH = 8  # nesting of a reply
MAX_INT_DIGITS = 20
MAX_NODES = 200_000
MAX_STRING = 100_000


# -- replies --------------------------------------------------------------------------------------
class _OutOfRangeError(ValueError):
    pass


def _int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _OutOfRangeError(f"an integer of {len(text)} digits")
    return int(text)


def _depth_exceeds(text: str, limit: int) -> bool:
    brackets = re.sub(r'"(?:[^"\\]|\\.)*"|[^\[\]{}"]', "", text)
    depth = 0
    for ch in brackets:
        if ch in "[{":
            depth += 1
            if depth > limit:
                return True
        elif ch in "]}":
            depth -= 1
    return False


def parse_reply(data: bytes, what: str) -> dict:
    """A reply from the host: JSON, at most 1 MiB, nested at most 8 deep, integers of at most 20 digits,
    strings and sizes bounded. Floats may be NaN or infinite here (actions are checked after)."""
    if len(data) > MAX_MESSAGE:
        raise ScoringError("bad-reply", f"{what} answered more than 1 MiB", f"{len(data)} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScoringError("bad-reply", f"{what} answered something that is not UTF-8 text", repr(data[:200])) from exc
    if _depth_exceeds(text, MAX_DEPTH):
        raise ScoringError("bad-reply", f"{what} answered JSON nested deeper than {MAX_DEPTH}", text[:200])
    try:
        obj = json.loads(text, parse_int=_int, parse_constant=float)
    except _OutOfRangeError as exc:
        raise ScoringError("bad-reply", f"{what} answered a number out of range", str(exc)) from exc
    except (ValueError, RecursionError, OverflowError, TypeError) as exc:
        raise ScoringError("bad-reply", f"{what} answered something that is not JSON", f"{exc}: {text[:200]}") from exc
    if not isinstance(obj, dict):
        raise ScoringError("bad-reply", f"{what} answered JSON that is not an object", text[:200])
    _check_tree(obj, what)
    return obj


def _check_tree(obj: Any, what: str) -> None:
    stack, nodes = [(obj, 0)], 0
    while stack:
        item, depth = stack.pop()
        nodes += 1
        if nodes > MAX_NODES or depth > MAX_DEPTH:
            raise ScoringError("bad-reply", f"{what} answered a reply too large or too deep")
        if isinstance(item, dict):
            if not all(isinstance(k, str) and len(k) <= 200 for k in item):
                raise ScoringError("bad-reply", f"{what} answered an object with a key too long")
            stack += [(v, depth + 1) for v in item.values()]
        elif isinstance(item, list):
            stack += [(v, depth + 1) for v in item]
        elif isinstance(item, str) and len(item) > MAX_STRING:
            raise ScoringError("bad-reply", f"{what} answered a string too long")


def to_action(agent: str, value: Any, agents: frozenset[str]) -> Any:
    """A JSON action -> what the env takes (float32 (1,) for CAVs, int for lights), checked."""
    if agent not in agents:
        raise ScoringError("bad-action", "an action for an unknown agent", f"agent {agent[:200]!r}")
    if agent.startswith("tl_"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScoringError("bad-action", "the action for a light must be an integer (0 keep, 1 switch)",
                          f"{agent}: {str(value)[:200]}")
        return value
    if isinstance(value, list) and len(value) != 1:
        raise ScoringError("bad-action", "the action for a CAV must have shape (1,): one acceleration (m/s^2)",
                      f"{agent}: {str(value)[:200]}")
    number = value[0] if isinstance(value, list) else value
    if isinstance(number, bool) or not isinstance(number, (int, float)):
        raise ScoringError("bad-action", "the action for a CAV must be a number (m/s^2)",
                           f"{agent}: {str(value)[:200]}")
    out = np.array([number], np.float64)
    if not np.all(np.isfinite(out)) or abs(float(number)) > np.finfo(np.float32).max:
        raise ScoringError("bad-action", "actions must be finite numbers (m/s^2)", f"{agent}: {str(value)[:200]}")
    return out.astype(np.float32)
