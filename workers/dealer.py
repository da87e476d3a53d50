"""A dealer of work items to workers that take them when they are ready for more.

A Ray actor of its own (no CPU reserved, nothing imported but Ray, so it starts in a
fraction of a second beside the workers): ``workers.pool.WorkerPool.stream_dealt``
makes one per job graph and hands each worker a :class:`Hand` on it. A worker that
has finished everything it took once none are left says so (:meth:`Hand.rest`); the
workers still busy then share their work with it (:meth:`Hand.helpers`,
``workers.backends.AssistedBackend``), so the job's last items run on every core.
"""

from __future__ import annotations

import time

import ray


@ray.remote(num_cpus=0)
class Dealer:
    """Indices ``todo`` handed out in order, each to one worker at a time
    (``WorkerPool.stream_dealt``); what a worker held when it restarted goes back."""

    def __init__(self, todo: list[int]):
        self.todo = list(todo)[::-1]  # a stack: the next index is the last
        self.held: dict[int, set] = {}
        self.resting: list[int] = []  # workers with nothing left, in the order they ran out

    def take(self, worker: int) -> int | None:
        if not self.todo:
            return None
        k = self.todo.pop()
        self.held.setdefault(worker, set()).add(k)
        return k

    def done(self, worker: int, k: int) -> None:
        self.held.get(worker, set()).discard(k)

    def restart(self, worker: int) -> None:
        self.todo.extend(sorted(self.held.pop(worker, set()), reverse=True))
        if worker in self.resting:  # it plans its first items again: busy
            self.resting.remove(worker)

    def rest(self, worker: int) -> None:
        if worker not in self.resting:
            self.resting.append(worker)

    def idle(self) -> list[int]:
        return list(self.resting)


class Hand:
    """A worker's side of a :class:`Dealer`: ``first``, the indices dealt with its call,
    then the dealer's; ``peers``, every worker's actor handle by index (picklable: it
    travels with the call)."""

    def __init__(self, dealer, worker: int, first: list[int], peers: list = (),
                 ask_every_s: float = 0.5):
        self.dealer, self.worker, self.first = dealer, worker, list(first)[::-1]
        self.peers, self.ask_every_s = list(peers), ask_every_s
        self._ask = None  # the dealer's answer on its way (:meth:`helpers`)
        self._asked = float("-inf")
        self._idle: list[int] = []
        self._lost: set[int] = set()

    def take(self) -> int | None:
        """The next index to work on, or None when none are left."""
        if self.first:
            return self.first.pop()
        return ray.get(self.dealer.take.remote(self.worker))

    def rest(self) -> None:
        """This worker has finished all it took and the dealer has none left: peers may
        send it their batches (``EvaluationWorker.work``) until the job graph ends."""
        self.dealer.rest.remote(self.worker)

    def helpers(self) -> list[tuple[int, object]]:
        """The resting peers, as (index, actor handle), as last heard from the dealer:
        never waits (the dealer is asked at most every ``ask_every_s``, a call of
        well under a millisecond)."""
        if len(self.peers) < 2:
            return []
        if self._ask is not None and ray.wait([self._ask], timeout=0)[0]:
            self._idle = [i for i in ray.get(self._ask) if i != self.worker]
            self._ask = None
        now = time.monotonic()
        if self._ask is None and now - self._asked >= self.ask_every_s:
            self._ask, self._asked = self.dealer.idle.remote(), now
        return [(i, self.peers[i]) for i in self._idle if i not in self._lost]

    def lost(self, i: int) -> None:
        """Peer ``i`` failed a call (it died, or restarted and lost what it was sent): it
        is not asked again."""
        self._lost.add(i)

    def done(self, k: int) -> None:
        """Index ``k`` is finished (its results sent); calls from one worker keep their
        order, so a later ``take`` sees it."""
        self.dealer.done.remote(self.worker, k)

    def restart(self) -> None:
        """Put back what this worker took from the dealer and did not finish (before it
        restarted); the indices dealt with the call come with it again. Not waited for:
        the dealer may still be starting, and this worker's later calls to it come after."""
        self.dealer.restart.remote(self.worker)
