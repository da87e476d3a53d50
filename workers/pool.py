"""A pool of :class:`workers.actor.EvaluationWorker` actors on a local or remote Ray."""

from __future__ import annotations

import logging
import os
import sys
import time

from wlplan.models.errors import InputError
from wlplan.workers.states import StatePacker, StatesMissing

log = logging.getLogger(__name__)

# A call's arguments and answers up to this size travel inside the call on the embedded
# Ray instead of through its object store (Ray's default: 100 kB). Most calls send more
# than that (the boxes of a round's new children; the median ~230 kB, the largest ~2 MB)
# and a third of the answers do: each such object costs the driver a put and a seal or a
# fetch, and the raylet's store its bookkeeping (docs/engine.md has the measurement).
_INLINE_BYTES = 8 << 20

# How often a pool that follows a cluster asks it for its CPUs: one GCS call, against
# rounds of ~50 ms, and a node's actors need seconds to start anyway.
_LOOK_EVERY_S = 2.0


def init_ray(*, address: str | None = None, workers: int | None = None) -> None:
    """Start the embedded local Ray (loopback only) or join the cluster at ``address``."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    # Ray's C++ core logs a warning per actor whose constructor arguments live in the object
    # store; the pool holds those references for the actors' lifetime, so it is noise here.
    os.environ.setdefault("RAY_BACKEND_LOG_LEVEL", "fatal")
    target = _resolve_address(address)
    host = target.rpartition(":")[0].strip("[]") if target else ""
    if address is None or host in ("localhost", "::1") or host.startswith("127."):
        # Must precede `import ray`: Ray then binds (and, for a loopback cluster, dials)
        # 127.0.0.1 only, instead of rewriting it to the host's network address.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    import signal

    import ray

    if ray.is_initialized():
        return
    sigterm = signal.getsignal(signal.SIGTERM)
    if address is None:
        # address="local" always starts a fresh Ray, even where RAY_ADDRESS is set or a
        # cluster is registered on this machine (it would reject num_cpus otherwise).
        # At least every core: a later pool in this process may want more workers than
        # the first one did, and actors beyond the CPU count would wait forever.
        store = _object_store_bytes()
        try:
            ray.init(address="local", num_cpus=max(workers or 0, os.cpu_count() or 1),
                     object_store_memory=store,
                     include_dashboard=False, log_to_driver=False, logging_level="ERROR",
                     _system_config={"max_direct_call_object_size": _INLINE_BYTES})
        except BaseException:
            # Ctrl-C while Ray starts: what it started so far (its agents outlive the
            # driver otherwise, one still listening on loopback) goes with us.
            ray.shutdown()
            raise
        _restore_sigterm(sigterm)
        return
    check_reachable(address)
    try:
        _connect(ray, address, _connect_timeout_s())
    except InputError:
        raise
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise InputError(f"cannot reach a Ray cluster at {address!r}: {exc}") from None
    _restore_sigterm(sigterm)


def _restore_sigterm(handler) -> None:
    """Put back the SIGTERM handler that was there before ``ray.init``.

    Ray's core installs its own, which prints a C++ stack dump and exits without
    the caller's cleanup; the CLI's handler (engine/cli.py) raises in the main
    thread instead, so the pool's shutdown and the cache's last flush run.
    """
    import signal
    import threading

    if handler is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)


def _connect_timeout_s() -> float:
    """How long joining a cluster may take: ``WLPLAN_CONNECT_TIMEOUT_S``, default 60 s."""
    return _seconds("WLPLAN_CONNECT_TIMEOUT_S", "60")


def _cluster_wait_s() -> float:
    """How long a pool waits for a cluster's CPUs: ``WLPLAN_CLUSTER_WAIT_S``, default 600 s.

    Ten minutes: after ``ray up`` or ``kubectl apply`` the worker nodes are still
    installing (torch alone is a large download) when the head already takes jobs.
    """
    return _seconds("WLPLAN_CLUSTER_WAIT_S", "600")


def _seconds(name: str, default: str) -> float:
    text = os.environ.get(name, default)
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise InputError(f"{name} must be a number of seconds > 0, got {text!r}")
    return value


def _connect(ray, address: str, timeout_s: float) -> None:
    """``ray.init(address)``, but an error after ``timeout_s`` instead of a hang.

    Where something that is not a Ray head listens on the port, the TCP check
    passes and ray.init retries for minutes; it runs in a thread here so the
    command can give up and say so (the thread is a daemon: it dies with the
    process).
    """
    import threading

    failed: list[BaseException] = []

    def connect():
        try:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR")
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            failed.append(exc)

    t = threading.Thread(target=connect, name="ray-connect", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        raise InputError(f"no Ray cluster answered at {address!r} within {timeout_s:.0f} s "
                         "(something listens there, but not a Ray head's GCS port?); "
                         "WLPLAN_CONNECT_TIMEOUT_S sets the wait")
    if failed:
        raise failed[0]


def _object_store_bytes() -> int:
    """The embedded Ray's object store: 1 GiB unless ``WLPLAN_OBJECT_STORE_MB`` says.

    Ray's default (30 % of RAM) lets the store's shared pages, once touched, stay
    resident in every process that mapped them: a 10-pile depth sweep's peak PSS
    was 4.1 GB with it. The pool only ever holds two rounds of pile states (a
    few hundred MB for dozens of searches); beyond the cap Ray spills to disk.
    """
    mb = os.environ.get("WLPLAN_OBJECT_STORE_MB", "1024")
    try:
        value = int(mb)
    except ValueError:
        raise InputError(f"WLPLAN_OBJECT_STORE_MB must be a whole number of MB, got {mb!r}") \
            from None
    if value < 100:
        raise InputError(f"WLPLAN_OBJECT_STORE_MB must be at least 100, got {value}")
    return value << 20


def _resolve_address(address: str | None) -> str | None:
    """``address``, with ``auto`` read as ``RAY_ADDRESS`` where that holds a HOST:PORT.

    Ray resolves ``auto`` the same way; doing it here too lets a loopback
    ``RAY_ADDRESS`` keep Ray on 127.0.0.1 (otherwise Ray rewrites it to this
    host's network address) and lets an address nobody listens on fail at once.
    """
    env = os.environ.get("RAY_ADDRESS", "").strip()
    if address == "auto" and env and env != "auto" and "://" not in env:
        return env
    return address


def check_reachable(address: str, timeout: float = 3.0) -> None:
    """Fail fast on a host:port nobody listens on (ray.init would retry for minutes)."""
    import socket

    address = _resolve_address(address)
    if address == "auto" or "://" in address:
        return  # resolved by Ray itself (a registered local cluster, Ray Client)
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--address must be HOST:PORT, 'auto' or ray://HOST:PORT, got {address!r}")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise InputError(f"cannot reach a Ray cluster at {address!r}: {exc}") from None


def wait_for_cpus(need: int, cpus, *, address: str, workers: int | None, timeout_s: float,
                  poll_s: float = 1.0, say=None, clock=time.monotonic,
                  sleep=time.sleep) -> int:
    """Wait until ``cpus()`` (the cluster's CPU count) reaches ``need``; returns the count.

    A cluster's head usually offers no CPUs and its worker nodes join minutes after
    it takes jobs, so a count taken at once would size the pool for a cluster still
    starting. One line on stderr when the wait starts and one whenever the count
    changes; after ``timeout_s`` a one-line :class:`InputError` that names both counts.
    """
    say = say or (lambda line: print(line, file=sys.stderr, flush=True))
    have = cpus()
    if have >= need:
        return have
    why = f"--workers {workers}" if workers else "at least one, for one worker"
    say(f"wlplan: waiting for {need} CPU(s) on the Ray cluster at {address} ({why}); "
        f"{have} there now; giving up after {timeout_s:g} s (WLPLAN_CLUSTER_WAIT_S)")
    start = clock()
    while clock() - start < timeout_s:
        sleep(poll_s)
        now = cpus()
        if now >= need:
            say(f"wlplan: {now} CPU(s) on the Ray cluster after {clock() - start:.0f} s")
            return now
        if now != have:
            say(f"wlplan: {now} of {need} CPU(s) on the Ray cluster after "
                f"{clock() - start:.0f} s")
            have = now
    hint = "lower --workers or add nodes" if workers else "are the worker nodes up?"
    raise InputError(f"waited {timeout_s:g} s for {need} CPU(s) on the Ray cluster at {address} "
                     f"({why}) and found {have}: {hint} (WLPLAN_CLUSTER_WAIT_S sets the wait)")


def _cluster_cpus() -> int:
    import ray

    return int(ray.cluster_resources().get("CPU", 0))


class WorkerPool:
    """K actors, each with its own world model and V-turn table, fed whole batches.

    On the embedded Ray, K is ``workers`` or one per core. On a cluster the pool
    first waits (:func:`wait_for_cpus`) for ``workers`` CPUs, or without it for at
    least one, and starts one actor per CPU there. Without ``workers`` it then
    follows the cluster: each CPU that joins later gets an actor, which takes
    batches from the round after its start-up (:meth:`end_round`).
    """

    def __init__(self, model, vturn, *, workers: int | None = None, address: str | None = None):
        t0 = time.perf_counter()
        init_ray(address=address, workers=workers)
        import ray

        # seconds to start (or join) Ray, and from there until every actor is ready
        self.startup = {"ray_start_s": time.perf_counter() - t0, "workers_ready_s": 0.0}

        if address is None:
            cpus = int(ray.cluster_resources().get("CPU", 1))
            n = workers or max(1, cpus)
            if n > cpus:
                raise InputError(f"{n} workers asked for, but the Ray cluster has {cpus} CPUs "
                                 "(each worker takes one)")
        else:
            found = wait_for_cpus(workers or 1, _cluster_cpus, address=address,
                                  workers=workers, timeout_s=_cluster_wait_s())
            n = workers or found
        self._model_ref, self._vturn_ref = ray.put(model), ray.put(vturn)
        # Core pinning by pool index is only right when all actors share this machine.
        self._pin = address is None
        self.actors = [self._start(i) for i in range(n)]
        self._follow = address is not None and not workers
        self._starting: list[tuple] = []  # (actor, its info() call): started, no work yet
        self._failed = 0  # CPUs whose actor failed to start: not tried again
        self._looked = time.monotonic()
        # actor index -> what that worker holds of the states sent to it (workers.states)
        self._packers: dict[int, StatePacker] = {}
        # call in flight that sends states -> (actor index, its packer's epoch, method,
        # states, other arguments, cost): what a worker that lost its store is sent again
        self._sent: dict = {}
        self.resent = 0  # calls sent again to a worker that had lost its states
        self._dealers: list = []  # stream_dealt's dealers in use (workers.dealer)
        self._next = 0
        self._owed: dict = {}  # call in flight -> (actor index, cost)
        self._load: dict[int, float] = {}  # actor index -> cost of its calls in flight
        # Wait for every actor's constructor (importing torch, unpacking the model: ~2 s)
        # here, so the job's wall-clock measures planning, not start-up, and a worker that
        # cannot start fails the job before anything is written.
        try:
            ray.get([a.info.remote() for a in self.actors])
        except ray.exceptions.RayActorError as exc:
            self.shutdown()
            why = [line for line in str(exc).splitlines() if line.strip()][-1]
            raise InputError(f"a worker failed to start: {why}") from None
        self.startup["workers_ready_s"] = time.perf_counter() - t0 - self.startup["ray_start_s"]

    def _start(self, index: int):
        from wlplan.workers.actor import EvaluationWorker

        return EvaluationWorker.remote(self._model_ref, self._vturn_ref, index, self._pin)

    def __len__(self) -> int:
        return len(self.actors)

    def end_round(self) -> None:
        """Between two rounds: a pool that follows its cluster grows here (:meth:`_grow`)."""
        if self._follow:
            self._grow()

    def _grow(self) -> None:
        """Give work to the actors that finished starting, and start one per new CPU.

        Between rounds, so a round's batches are cut for the actors it is sent to:
        an actor takes batches only once its constructor has returned
        (importing torch, unpacking the model: seconds), never holding up a round.
        """
        import ray

        if self._starting:
            calls = [call for _, call in self._starting]
            ready, _ = ray.wait(calls, num_returns=len(calls), timeout=0)
            ready = set(ready)
            started = [x for x in self._starting if x[1] in ready]
            self._starting = [x for x in self._starting if x[1] not in ready]
            for actor, call in started:
                try:
                    ray.get(call)
                except ray.exceptions.RayError as exc:
                    self._failed += 1
                    log.warning("a worker on a new node failed to start; the job goes on "
                                "without it: %s", exc)
                    ray.kill(actor, no_restart=True)
                    continue
                self.actors.append(actor)
                log.info("worker %d joined the pool", len(self.actors))
        now = time.monotonic()
        if now - self._looked < _LOOK_EVERY_S:
            return
        self._looked = now
        known = len(self.actors) + len(self._starting) + self._failed
        for i in range(known, _cluster_cpus()):
            actor = self._start(i)
            self._starting.append((actor, actor.info.remote()))

    def settle(self) -> None:
        """Forget the load of the calls that have finished (one ``ray.wait``): before a
        round's batches are placed, not before each."""
        import ray

        if self._owed:
            done, _ = ray.wait(list(self._owed), num_returns=len(self._owed), timeout=0,
                               fetch_local=False)
            for fut in done:
                self._settle(fut)

    def submit(self, method: str, *args, states: list | None = None, cost: float = 1.0,
               settle: bool = True):
        """Send one batch to the actor with the least work in flight, ties to the next in
        turn; returns a future. ``cost``: the batch's work in any unit shared by all
        calls (the backends give its states: evaluating a state and expanding one cost
        about the same). With two groups of searches in flight,
        a round's batches then fill in behind what each worker still has of the other
        group's, instead of queueing behind the busier one. ``settle=False``: the caller
        has just called :meth:`settle` for a run of submits. ``states``: pile states
        the call takes first, packed for the actor it goes to (``workers.states``: what
        that worker holds travels as its hash), as ``(payload, evicted, reset)``."""
        if settle:
            self.settle()
        n = len(self.actors)
        i = min(range(n), key=lambda j: (self._load.get((self._next + j) % n, 0.0), j))
        i = (self._next + i) % n
        self._next = i + 1
        return self._submit_to(i, method, args, states, cost)

    def _submit_to(self, i: int, method: str, args: tuple, states, cost: float):
        if states is None:
            fut = getattr(self.actors[i], method).remote(*args)
        else:
            packer = self._packers.setdefault(i, StatePacker())
            fut = getattr(self.actors[i], method).remote(*packer.pack(states), *args)
            self._sent[fut] = (i, packer.epoch, method, states, args, cost)
        self._owed[fut] = (i, cost)
        self._load[i] = self._load.get(i, 0.0) + cost
        return fut

    def _resend(self, fut):
        """A call whose worker holds none of the states it named (Ray restarted it):
        that worker's record starts afresh and the call goes to it again."""
        i, epoch, method, states, args, cost = self._sent.pop(fut)
        packer = self._packers[i]
        if packer.epoch == epoch:  # the first of its calls to fail: forget what it held
            log.warning("worker %d lost the states it held (restarted?); sending them again",
                        i)
            packer.reset()
        self.resent += 1
        return self._submit_to(i, method, args, states, cost)

    def _settle(self, fut) -> None:
        owed = self._owed.pop(fut, None)
        if owed is not None:
            self._load[owed[0]] -= owed[1]

    def as_completed(self, futures: list):
        """``(index into futures, result)`` for each call, in the order they finish; a
        call that met :class:`workers.states.StatesMissing` is sent again first."""
        import ray

        index = {fut: i for i, fut in enumerate(futures)}
        waiting = list(futures)
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1, fetch_local=True)
            for fut in done:
                self._settle(fut)
                try:
                    value = ray.get(fut)
                except StatesMissing:
                    again = self._resend(fut)
                    index[again] = index.pop(fut)
                    waiting.append(again)
                    continue
                self._sent.pop(fut, None)
                yield index[fut], value

    def call_each(self, fn, calls: list[tuple]):
        """``fn(model, vturn, *args)`` for each ``args`` of ``calls``, dealt round robin
        over the actors (``EvaluationWorker.call``): yields the results in order, with at
        most two calls per actor in flight, so a long list never holds every answer in
        memory (or in the object store) at once."""
        import ray

        n = len(self.actors)
        pending: list = []
        for i, args in enumerate(calls):
            pending.append(self.actors[i % n].call.remote(fn, *args))
            if len(pending) >= 2 * n:
                yield ray.get(pending.pop(0))
        while pending:
            yield ray.get(pending.pop(0))

    def stream_dealt(self, fn, items: list, first: int, *args):
        """``fn(model, vturn, items, hand, *args)`` on every actor at once, each a generator
        (``EvaluationWorker.stream``) that takes the indices of ``items`` it works on
        through ``hand`` (a ``workers.dealer.Hand``), as many as it likes, whenever it
        likes, until none are left: ``first`` of them each dealt with the call (round
        robin, in order), the rest from one ``workers.dealer.Dealer``, which starts while
        the workers plan their first. Yields ``(actor index, item)`` for every item of
        every actor's generator as it arrives.

        ``items`` travel once, through the object store. An actor that dies is restarted
        by Ray, which runs its generator again (``_ACTOR_OPTIONS``), its first indices
        with it: the generator's first ``hand.restart()`` puts back what it had taken
        from the dealer and not reported done, so another actor, or itself, takes those
        again; its items may then come twice. Each hand also carries every actor's
        handle, so a worker can send its batches to peers that have finished theirs
        (``workers.backends.AssistedBackend``).
        """
        import ray
        from wlplan.workers.dealer import Dealer, Hand

        n = len(self.actors)
        dealt = min(len(items), first * n)
        ref = ray.put(items)
        dealer = Dealer.remote(list(range(dealt, len(items))))
        # Killed once every worker's generator has ended; on an error or Ctrl-C, after
        # the workers (shutdown): a worker still asking a dead dealer would fail loudly.
        self._dealers.append(dealer)
        gens = {self.actors[i].stream.remote(
            fn, ref, Hand(dealer, i, list(range(i, dealt, n)), self.actors), *args): i
            for i in range(n)}
        while gens:
            ready, _ = ray.wait(list(gens), num_returns=1)
            gen = ready[0]
            try:
                item = ray.get(next(gen))
            except StopIteration:
                del gens[gen]
                continue
            yield gens[gen], item
        self._dealers.remove(dealer)
        ray.kill(dealer)

    def info(self, timeout_s: float | None = None) -> list[dict]:
        """Each actor's counters (``EvaluationWorker.info``); ``timeout_s`` bounds the wait."""
        import ray

        return ray.get([a.info.remote() for a in self.actors], timeout=timeout_s)

    def shutdown(self) -> None:
        import ray

        for a in self.actors + [actor for actor, _ in self._starting] + self._dealers:
            ray.kill(a, no_restart=True)
        self.actors, self._starting, self._dealers = [], [], []

