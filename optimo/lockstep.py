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
    __slots__ = ("point", "waiting", "reply", "answered", "done", "result", "error")

    def __init__(self) -> None:
        self.point = None
        self.waiting = self.answered = self.done = False
        self.reply = self.result = self.error = None


def lockstep(searches: Sequence[Callable[[Callable[[Any], Any]], Any]],
             evaluate: Callable[[list[int], list[Any]], Sequence[Any]]) -> list:
    """Run ``searches`` concurrently, batching their requests; return their results in order.

    Each search is called as ``search(request)``; ``request(point)`` blocks until the round's
    ``evaluate(indices, points)`` has run and returns the reply for ``point``. ``evaluate``
    gets the indices of the searches that posted and their points, and returns one reply per
    point. An exception raised by a search is re-raised here (the first in order) after all
    searches have ended; one raised by ``evaluate`` ends every search and is re-raised.
    """
    slots = [_Slot() for _ in searches]
    cond = threading.Condition()
    failure: list[BaseException] = []

    def requester(slot: _Slot):
        def request(point):
            with cond:
                if failure:                   # the run is being unwound
                    raise _Aborted
                slot.point, slot.waiting = point, True
                cond.notify_all()
                cond.wait_for(lambda: slot.answered)
                slot.answered = False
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
                cond.notify_all()

    threads = [threading.Thread(target=runner, args=(s, slot), daemon=True)
               for s, slot in zip(searches, slots)]
    for t in threads:
        t.start()
    try:
        while True:
            with cond:
                cond.wait_for(lambda: all(s.done or s.waiting for s in slots))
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
                for n, reply in zip(live, replies):
                    slots[n].reply, slots[n].waiting, slots[n].answered = reply, False, True
                cond.notify_all()
            if failure:
                break
    except BaseException as exc:  # noqa: BLE001 (an interrupt while waiting: unwind the searches)
        failure.append(exc)
    finally:
        if failure:                # release every search still waiting for a reply
            with cond:
                for slot in slots:
                    if slot.waiting:
                        slot.waiting, slot.answered = False, True
                cond.notify_all()
        for t in threads:
            t.join()
    if failure:
        raise failure[0]
    for slot in slots:
        if slot.error is not None:
            raise slot.error
    return [slot.result for slot in slots]
