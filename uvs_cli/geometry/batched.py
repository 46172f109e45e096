"""Run many per-frame computations together: each is a generator that yields what it needs
computed (a request) and is sent the answer, and ``drive`` answers the requests of all of them
at once, round by round. Each computation stays the frame's own; only the answering is shared
(one numpy pass for many frames instead of one each, which is most of the cost of small work).
"""

from __future__ import annotations

from typing import Any, Callable, Generator, Sequence


class Failed:
    """An answer that is an exception: thrown into the generator that asked, where it is raised
    as it would be had that generator computed the answer itself."""

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc


def drive(runs: Sequence[Generator[Any, Any, Any]], answer: Callable[[list[Any]], list[Any]]) -> list[Any]:
    """The return values of ``runs``. Each round, every generator still running has asked one
    request; ``answer`` gets them all (in the order of ``runs``) and returns one answer each
    (a Failed to raise an exception in that generator)."""
    out: list[Any] = [None] * len(runs)
    asked: dict[int, Any] = {}

    def advance(i: int, reply: Any) -> None:
        try:
            asked[i] = runs[i].throw(reply.exc) if isinstance(reply, Failed) else runs[i].send(reply)
        except StopIteration as stop:
            out[i] = stop.value

    for i in range(len(runs)):
        advance(i, None)
    while asked:
        order = sorted(asked)
        replies = answer([asked.pop(i) for i in order])
        for i, reply in zip(order, replies):
            advance(i, reply)
    return out
