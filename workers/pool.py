"""A pool of :class:`workers.actor.EvaluationWorker` actors on a local or remote Ray."""

from __future__ import annotations

import os

from wlplan.models.errors import InputError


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
                     include_dashboard=False, log_to_driver=False, logging_level="ERROR")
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
    text = os.environ.get("WLPLAN_CONNECT_TIMEOUT_S", "60")
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise InputError(f"WLPLAN_CONNECT_TIMEOUT_S must be a number of seconds > 0, got {text!r}")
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


class WorkerPool:
    """K actors, each with its own world model and V-turn table, fed whole batches."""

    def __init__(self, model, vturn, *, workers: int | None = None, address: str | None = None):
        init_ray(address=address, workers=workers)
        import ray
        from wlplan.workers.actor import EvaluationWorker

        cpus = int(ray.cluster_resources().get("CPU", 1))
        n = workers or max(1, cpus)
        if n > cpus:
            raise InputError(f"{n} workers asked for, but the Ray cluster has {cpus} CPUs "
                             "(each worker takes one)")
        self._model_ref, self._vturn_ref = ray.put(model), ray.put(vturn)
        # Core pinning by pool index is only right when all actors share this machine.
        pin = address is None
        self.actors = [EvaluationWorker.remote(self._model_ref, self._vturn_ref, i, pin)
                       for i in range(n)]
        # state hash -> (bundle ObjectRef, index), for the states of this round and the
        # last one: an Expand round sends the states the round before evaluated, and
        # nothing older is sent again (the coordinator's cache answers it). Holding more
        # only pins object-store memory (an LRU of 4,096 states pinned ~1 GB).
        self._refs: dict[str, tuple] = {}
        self._last_refs: dict[str, tuple] = {}
        self._next = 0
        # Wait for every actor's constructor (importing torch, unpacking the model: ~2 s)
        # here, so the job's wall-clock measures planning, not start-up, and a worker that
        # cannot start fails the job before anything is written.
        ray.get([a.info.remote() for a in self.actors])

    def __len__(self) -> int:
        return len(self.actors)

    def put(self, items: list[tuple[str, object]]) -> tuple[list, list[tuple[int, int]]]:
        """Object-store addresses of the states ``[(content hash, hf), ...]``.

        The states not sent in this round or the last go into the store together, as
        one bundle: a ``ray.put`` costs ~0.7 ms whatever its size, ~30 of them per
        round were a tenth of a job's wall-clock, and a bundle of a batch's new
        states is one. Returns the distinct bundle references and, per state,
        (index into those references, index inside that bundle).
        """
        import ray

        found, new = {}, []
        for key, hf in items:
            if key in found:
                continue
            at = self._refs.get(key) or self._last_refs.get(key)
            if at is None:
                new.append((key, hf))
            else:
                found[key] = at
        if new:
            ref = ray.put(tuple(hf for _, hf in new))
            for i, (key, _) in enumerate(new):
                found[key] = (ref, i)
        refs, slot = [], {}
        picks = []
        for key, _ in items:
            ref, i = found[key]
            self._refs[key] = (ref, i)
            b = slot.setdefault(ref, len(refs))
            if b == len(refs):
                refs.append(ref)
            picks.append((b, i))
        return refs, picks

    def end_round(self) -> None:
        """Release the references of states not sent in this round or the last."""
        self._last_refs, self._refs = self._refs, {}

    def submit(self, method: str, *args):
        """Send one batch to the next actor (round robin); returns a future."""
        actor = self.actors[self._next % len(self.actors)]
        self._next += 1
        return getattr(actor, method).remote(*args)

    def gather(self, futures: list) -> list:
        import ray

        return ray.get(futures)

    def info(self, timeout_s: float | None = None) -> list[dict]:
        """Each actor's counters (``EvaluationWorker.info``); ``timeout_s`` bounds the wait."""
        import ray

        return ray.get([a.info.remote() for a in self.actors], timeout=timeout_s)

    def shutdown(self) -> None:
        import ray

        for a in self.actors:
            ray.kill(a, no_restart=True)
        self.actors = []
