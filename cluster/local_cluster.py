"""A multi-node Ray cluster on this machine, bound to loopback, for trying ``--address``.

Each "node" is a separate raylet with its own CPUs and object store, so actors
and object transfers behave as they do across machines, without a network::

    python3 cluster/local_cluster.py --nodes 2 --cpus-per-node 1
    # prints the address, e.g. 127.0.0.1:62011; then, in another shell:
    wlplan run examples/reference.toml --out out/reference --address 127.0.0.1:62011

For a loopback address ``wlplan run`` sets RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0
itself (without it Ray would rewrite 127.0.0.1 to this host's network address
and wait there); a shell that exports it as 1 overrides that. The cluster keeps its own Ray
temp folder (``private_ray_tmpdir``), so a plain ``ray.init()`` elsewhere on
the machine never finds and joins it; ``--address auto`` does not find it either.

Ctrl-C stops it. Importable too: ``start_local_cluster(nodes=2, cpus_per_node=1)``
returns the started :class:`ray.cluster_utils.Cluster` (call its ``shutdown()``),
and ``add_local_node(cluster)`` adds a node to it, as a machine joining would.
"""

from __future__ import annotations

import os

# Must precede `import ray` (anywhere in the process): Ray then binds 127.0.0.1 only.
# Forced, not defaulted: this script never serves anything but loopback.
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import importlib.util  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

LOOPBACK = "127.0.0.1"


def start_local_cluster(nodes: int = 2, cpus_per_node: int = 1, *, dashboard: bool = False,
                        object_store_mb: int = 150):
    """A started ``ray.cluster_utils.Cluster`` of ``nodes`` raylets on 127.0.0.1.

    The head is one of the ``nodes`` and has ``cpus_per_node`` CPUs like the rest,
    so actors land on every node. Ray's token authentication is on, with the
    token in ``~/.ray/auth_token`` (created if missing), so drivers run by the same
    user on this machine connect with nothing to configure. ``dashboard`` also
    starts the dashboard (job submission API) on 127.0.0.1:8265.
    """
    if nodes < 1 or cpus_per_node < 1:
        raise ValueError(f"need nodes >= 1 and cpus_per_node >= 1, got {nodes}, {cpus_per_node}")
    from ray._private import ray_constants

    if ray_constants.ENABLE_RAY_CLUSTER:
        raise RuntimeError("ray was imported before RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 was set; "
                           "import cluster/local_cluster.py (or set the variable) first")
    from ray.cluster_utils import Cluster

    head = dict(_node_args(cpus_per_node, object_store_mb), include_dashboard=dashboard,
                dashboard_host=LOOPBACK)
    # Token auth, as Ray clients expect by default; it sets RAY_AUTH_MODE in this process.
    cluster = Cluster(initialize_head=True, head_node_args=head, enable_token_auth=True)
    try:
        for _ in range(nodes - 1):
            add_local_node(cluster, cpus_per_node, object_store_mb=object_store_mb)
        cluster.wait_for_nodes()
    except BaseException:
        cluster.shutdown()
        raise
    return cluster


def add_local_node(cluster, cpus: int = 1, *, object_store_mb: int = 150):
    """One more raylet on 127.0.0.1 in a started cluster (a node joining); returns it."""
    return cluster.add_node(**_node_args(cpus, object_store_mb))


def _node_args(cpus: int, object_store_mb: int) -> dict:
    return dict(num_cpus=cpus, node_ip_address=LOOPBACK,
                object_store_memory=object_store_mb * 1024 * 1024)


@contextlib.contextmanager
def private_ray_tmpdir():
    """``RAY_TMPDIR`` set to a new folder for the block (removed after it).

    The cluster's sessions, sockets and its ``ray_current_cluster`` address file
    go there instead of ``/tmp/ray``: a plain ``ray.init()`` elsewhere on this
    machine (another user's embedded Ray, a test run) would otherwise find the
    cluster and join it instead of starting its own.
    """
    old = os.environ.get("RAY_TMPDIR")
    path = tempfile.mkdtemp(prefix="wlray-")  # short: Unix socket paths are limited to 107 bytes
    os.environ["RAY_TMPDIR"] = path
    try:
        yield path
    finally:
        if old is None:
            os.environ.pop("RAY_TMPDIR", None)
        else:
            os.environ["RAY_TMPDIR"] = old
        shutil.rmtree(path, ignore_errors=True)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--nodes", type=int, default=2, help="raylets, the head included (default 2)")
    p.add_argument("--cpus-per-node", type=int, default=1, help="CPUs each node offers (default 1)")
    p.add_argument("--dashboard", action="store_true",
                   help="also start the dashboard on 127.0.0.1:8265 (for `ray job submit`)")
    p.add_argument("--seconds", type=float, default=None,
                   help="stop after this many seconds (default: run until Ctrl-C)")
    args = p.parse_args(argv)
    if args.nodes < 1 or args.cpus_per_node < 1:
        p.error(f"need --nodes >= 1 and --cpus-per-node >= 1, got {args.nodes}, "
                f"{args.cpus_per_node}")
    if args.dashboard and importlib.util.find_spec("aiohttp") is None:
        # Ray would start the head, fail on the missing module and leave a traceback.
        p.error("--dashboard needs Ray's dashboard packages: pip install -e '.[cluster]' "
                "(ray[default])")
    with private_ray_tmpdir() as tmp:
        cluster = start_local_cluster(args.nodes, args.cpus_per_node, dashboard=args.dashboard)
        # After the start, replacing the head node's own handler (drain, then exit 1):
        # `kill PID` stops the cluster as cleanly as Ctrl-C.
        signal.signal(signal.SIGTERM, _interrupt)
        _serve(cluster, args, tmp)
    return 0


def _serve(cluster, args, tmp: str) -> None:
    try:
        print(f"Ray cluster: {args.nodes} nodes x {args.cpus_per_node} CPU on {LOOPBACK} "
              f"(Ray temp folder {tmp})", flush=True)
        print(f"address: {cluster.address}", flush=True)
        print(f"  wlplan run JOB.toml --out DIR --address {cluster.address}", flush=True)
        if args.dashboard:
            url = f"http://{cluster.webui_url}"
            print(f"dashboard: {url}  (ray job submit --address {url} -- "
                  "wlplan run ... --address auto)", flush=True)
        print("Ctrl-C stops it.", flush=True)
        deadline = None if args.seconds is None else time.monotonic() + args.seconds
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        cluster.shutdown()
        print("cluster stopped", flush=True)


if __name__ == "__main__":
    sys.exit(main())
