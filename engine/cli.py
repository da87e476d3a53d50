"""``wlplan``: the command-line face of the engine.

Each sub-command lives in its own module under ``engine/commands`` and exposes
``register(subparsers)``; heavy imports happen inside the command so that
``wlplan --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import threading
from pathlib import Path

from wlplan.models.errors import InputError

# Sub-command modules, in the order ``--help`` lists them.
_COMMANDS = (
    "wlplan.engine.commands.demo",
    "wlplan.engine.commands.simulate",
    "wlplan.engine.commands.pile",
    "wlplan.engine.commands.vturn",
    "wlplan.engine.commands.dataset",
    "wlplan.engine.commands.train",
    "wlplan.engine.commands.eval_model",
    "wlplan.engine.commands.plan",
    "wlplan.engine.commands.run",
    "wlplan.engine.commands.cache",
    "wlplan.engine.commands.report",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wlplan", description="Planning engine for autonomous wheel-loader loading cycles."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue  # a command whose module is not in this build
        module.register(sub)
    for command in sub.choices.values():
        _harden(command)
    return parser


# Python 3.11's argparse takes only -5 and -.5 for negative numbers: on its own it fails
# `--dig 2 3 -1e1` with "expected 3 arguments", -1e1 read as an unknown option. Newer argparse
# uses the first pattern itself; -inf and -nan are let through so that finite_float
# names them. No sub-command has options that look like these.
_NEGATIVE_NUMBER = re.compile(r"-\.?\d|-(inf|nan)", re.IGNORECASE)


def _harden(parser: argparse.ArgumentParser) -> None:
    """Values argparse would misread: negative numbers with exponents, empty paths."""
    parser._negative_number_matcher = _NEGATIVE_NUMBER
    for action in parser._actions:
        if action.type is Path:
            action.type = _path


def _path(text: str) -> Path:
    """argparse type of path arguments. Path("") is the current folder: `--out ""` (an
    unset variable, usually) would write results into it."""
    if not text:
        raise argparse.ArgumentTypeError("empty path; name a file or folder "
                                         "(. for the current folder)")
    return Path(text)


def main(argv: list[str] | None = None) -> int:
    # Ray reads these at import; set them before any command can import it.
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    parser = build_parser()
    args = parser.parse_args(argv)
    previous = _terminate_on_sigterm()
    _TERMINATED.clear()
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"wlplan {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        # Ray's waits turn any exception a signal handler raises into a plain
        # KeyboardInterrupt: the handler's flag says which signal it was.
        if isinstance(exc, _Terminated) or _TERMINATED.is_set():
            print(f"wlplan {args.command}: terminated", file=sys.stderr)
            return 143
        print(f"wlplan {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`wlplan ... | head`): not an error of ours; stop quietly
        # (Python's advice: point stdout at devnull so the exit's flush does not fail again)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:
        # last resort: commands check their paths up front, but a disk can fill or a
        # folder change under a running command
        print(f"wlplan {args.command}: error: {_os_error(exc, args)}", file=sys.stderr)
        return 2
    finally:
        if previous is not None:  # main() inside another program (a test): give it back
            import signal

            signal.signal(signal.SIGTERM, previous)
        if argv is None:
            _stop_ray()


def _stop_ray() -> None:
    """Shut the embedded Ray down now, as the command line's last step: Ray's own exit
    hook does the same after half a second's pause for log lines that ``log_to_driver=
    False`` never prints. (``main([...])`` inside another program leaves Ray up.)"""
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


_TERMINATED = threading.Event()  # set by the SIGTERM handler


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C, so ``finally`` blocks run (the
    worker pool's shutdown, the cache's last flush) and the exit is one line, 143."""


def _terminate_on_sigterm():
    """Install the SIGTERM handler; returns the one it replaced (None: none installed)."""
    import signal

    if threading.current_thread() is not threading.main_thread():
        return None  # main() called from a thread: leave the process's handler alone

    def handler(signum, frame):
        _TERMINATED.set()
        raise _Terminated()

    return signal.signal(signal.SIGTERM, handler)


def _os_error(exc: OSError, args) -> str:
    """One line for an OSError: on an output (under --out, --cache-dir or --cache, the
    --plot file, or a temp file beside one) it is a failed write, not a missing input."""
    name = exc.filename
    why = exc.strerror or str(exc)
    if name is None:
        return why
    name = os.fsdecode(name)
    f = os.path.abspath(name)
    for key in ("out", "cache_dir", "cache", "plot"):
        o = getattr(args, key, None)
        if not isinstance(o, str | os.PathLike):
            continue
        o = os.path.abspath(o)
        base = os.path.basename(o)
        if (f == o or f.startswith(o + os.sep) or (os.path.dirname(f) == os.path.dirname(o)
                                                  and os.path.basename(f).startswith(
                                                      (base, "." + base)))):
            folder = os.path.dirname(name)
            if isinstance(exc, FileNotFoundError) and folder and not os.path.isdir(folder):
                return f"cannot write {name}: folder {folder} does not exist"
            return f"cannot write {name}: {why}"
    if isinstance(exc, FileNotFoundError):
        return f"file not found: {name}"
    return f"{name}: {why}"


def console() -> None:
    """The ``wlplan`` command: :func:`main`, then a quick exit.

    When main returns, every output is written (synchronously, each file atomically)
    and the embedded Ray is down. What the interpreter would still do is the exit
    handlers (run here: logging's flush, finalizers, ≈ 0.03 s) and then unloading every
    module, ≈ 1.1 s with torch and Ray loaded on a 2-core machine, which does nothing
    for the user; ``os._exit`` skips it once the streams are flushed. A non-daemon
    thread still running (none of ours is) gets the ordinary exit, which waits for it.
    """
    import atexit
    import threading

    code = main()
    if any(t.is_alive() and not t.daemon and t is not threading.main_thread()
           for t in threading.enumerate()):
        sys.exit(code)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more to say
            pass
    os._exit(code)


if __name__ == "__main__":
    console()
