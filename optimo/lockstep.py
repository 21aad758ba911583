"""Run several iterative searches in lockstep so that their evaluations are batched.

``scipy.optimize.minimize`` calls its objective one point at a time. Personalisation climbs
from several starting points, and evaluating their points together
(:class:`optimo.batched.BatchedLikelihood`) is far cheaper than one by one. :func:`lockstep`
runs each search in its own thread; the objective of a search posts its point and blocks. Once
every live search has posted a point (or finished), the caller's ``evaluate`` receives all of
them in one call, and each search resumes with its reply. Only one thread computes at a time,
and the rounds depend only on the searches, never on thread timing: the same inputs give the
same rounds and the same results.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any


class _Aborted(BaseException):
    """Raised inside a search when ``evaluate`` failed, to unwind it."""


class _Slot:
    __slots__ = ("point", "waiting", "reply", "done", "result", "error", "answered")

    def __init__(self) -> None:
        self.point = None
        self.waiting = self.done = False
        self.reply = self.result = self.error = None
        self.answered = threading.Event()


def lockstep(searches: Sequence[Callable[[Callable[[Any], Any]], Any]],
             evaluate: Callable[[list[int], list[Any]], Sequence[Any]]) -> list:
    """Run ``searches`` concurrently, batching their requests; return their results in order.

    Each search is called as ``search(request)``; ``request(point)`` blocks until the round's
    ``evaluate(indices, points)`` has run and returns the reply for ``point``. ``evaluate``
    gets the indices of the searches that posted and their points, and returns one reply per
    point. An exception raised by a search is re-raised here (the first in order) after all
    searches have ended; one raised by ``evaluate`` ends every search and is re-raised.

    A round waits until every live search has posted or finished; each search waits on its own
    event, so a round costs O(searches), and hundreds of searches (a cohort's users) run side
    by side.
    """
    slots = [_Slot() for _ in searches]
    cond = threading.Condition()
    failure: list[BaseException] = []
    # searches of this round that have neither posted a point nor finished
    pending = [len(slots)]

    def arrive() -> None:           # under cond
        pending[0] -= 1
        if pending[0] == 0:
            cond.notify()

    def requester(slot: _Slot):
        def request(point):
            if failure:                       # the run is being unwound
                raise _Aborted
            slot.answered.clear()
            with cond:
                slot.point, slot.waiting = point, True
                arrive()
            slot.answered.wait()
            if failure:
                raise _Aborted
            return slot.reply
        return request

    def runner(search, slot: _Slot) -> None:
        try:
            slot.result = search(requester(slot))
        except _Aborted:
            pass
        except BaseException as exc:  # noqa: BLE001 (re-raised in the caller's thread)
            slot.error = exc
        finally:
            with cond:
                slot.done = True
                arrive()

    threads = [threading.Thread(target=runner, args=(s, slot), daemon=True)
               for s, slot in zip(searches, slots)]
    for t in threads:
        t.start()
    try:
        while True:
            with cond:
                cond.wait_for(lambda: pending[0] == 0)
                live = [n for n, s in enumerate(slots) if s.waiting and not s.done]
                if not live:
                    break
                points = [slots[n].point for n in live]
            try:
                replies = list(evaluate(live, points))
                if len(replies) != len(live):
                    raise ValueError(f"evaluate returned {len(replies)} replies for "
                                     f"{len(live)} points")
            except BaseException as exc:  # noqa: BLE001
                failure.append(exc)
                replies = [None] * len(live)
            with cond:
                pending[0] = len(live)
                for n, reply in zip(live, replies):
                    slots[n].reply, slots[n].waiting = reply, False
            for n in live:
                slots[n].answered.set()
            if failure:
                break
    except BaseException as exc:  # noqa: BLE001 (an interrupt while waiting: unwind the searches)
        failure.append(exc)
    finally:
        if failure:                # release every search still waiting for a reply
            with cond:
                for slot in slots:
                    slot.waiting = False
            for slot in slots:
                slot.answered.set()
        for t in threads:
            t.join()
    if failure:
        raise failure[0]
    for slot in slots:
        if slot.error is not None:
            raise slot.error
    return [slot.result for slot in slots]


def lockstep_steps(searches: Sequence[Any],
                   evaluate: Callable[[list[int], list[Any]], Sequence[Any]],
                   done: Callable[[int, Any], None] | None = None) -> list:
    """:func:`lockstep` for searches written as generators, in this thread.

    Each search yields the point it wants evaluated and is sent the reply; its return value
    (``StopIteration.value``) is its result. Every round, the searches still running have
    posted one point each; ``evaluate(indices, points)`` answers them all, as in
    :func:`lockstep`, and the same searches give the same rounds and results as there.
    ``done(index, result)`` is called as each search ends, before the next round.
    """
    searches = list(searches)
    results: list[Any] = [None] * len(searches)
    points: dict[int, Any] = {}
    for n, gen in enumerate(searches):
        try:
            points[n] = next(gen)
        except StopIteration as end:
            results[n] = end.value
            if done is not None:
                done(n, end.value)
    while points:
        live = sorted(points)
        replies = list(evaluate(live, [points[n] for n in live]))
        if len(replies) != len(live):
            raise ValueError(f"evaluate returned {len(replies)} replies for {len(live)} points")
        for n, reply in zip(live, replies):
            try:
                points[n] = searches[n].send(reply)
            except StopIteration as end:
                del points[n]
                results[n] = end.value
                if done is not None:
                    done(n, end.value)
    return results
