"""Running independent jobs (curve episodes, training runs) on Ray, with local processes as the
default.

Ray is an optional extra (``pip install chico-hrc[ray]``): nothing here imports it until a
``--ray`` address is given, so the package imports and runs without it. ``--ray`` takes

* ``auto``: the running cluster (``RAY_ADDRESS``, or the one ``ray start --head`` started here);
* ``local``: a fresh Ray instance in this process with this machine's CPUs (shut down after);
* ``HOST:PORT`` or ``ray://HOST:PORT``: a cluster's head (GCS port, or the Ray Client port).

An address is probed with a plain TCP connect first, so one that nothing answers fails in
seconds with a clear message instead of Ray's long connection retries. Every node must have
chico-hrc (this version) installed: tasks refer to the package's functions by module path.

:func:`ray_map` and :func:`local_map` share one contract: they yield an :class:`Outcome` per
job as jobs finish (in completion order), a failed job becoming an outcome with its error
instead of stopping the others, so the caller can write each finished result at once.
"""

from __future__ import annotations

import socket
import traceback
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from hrc_env.errors import ConfigError, HRCError

#: Seconds a TCP connect to a ``--ray HOST:PORT`` may take before the address is refused.
PROBE_TIMEOUT_S = 3.0
#: Address values that are not HOST:PORT.
SPECIAL_ADDRESSES = ("auto", "local")
_INSTALL_HINT = "install the optional extra: pip install 'chico-hrc[ray]'"


class JobsFailed(HRCError, RuntimeError):
    """Some jobs failed (after their retries); the finished ones were kept."""


@dataclass(frozen=True)
class Outcome:
    """One finished job: its result, or why it failed (after any retries)."""

    job: Any
    result: Any = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def parse_address(address: str) -> tuple[str, int]:
    """``(host, port)`` of ``HOST:PORT`` or ``ray://HOST:PORT``; ConfigError otherwise."""
    text = address.removeprefix("ray://")
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--ray {address!r}: expected 'auto', 'local', HOST:PORT or "
                          f"ray://HOST:PORT (for example 10.0.0.5:6379)")
    return host.strip("[]"), int(port)


def probe(address: str, timeout: float = PROBE_TIMEOUT_S) -> None:
    """Raise ConfigError unless something accepts a TCP connection at ``address``."""
    host, port = parse_address(address)
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise ConfigError(
            f"--ray {address}: no Ray cluster reachable at {host}:{port} ({reason}; the "
            f"probe waits at most {timeout:g} s); start one with 'ray start --head' and pass "
            f"its address, use '--ray auto' for the cluster on this machine, '--ray local' "
            f"for a fresh local instance, or leave --ray out to use local processes") from None


def import_ray():
    """The ``ray`` module, or ConfigError naming the extra to install."""
    try:
        import ray
    except ImportError as exc:
        raise ConfigError(f"--ray needs the Ray package, which is not installed ({exc}); "
                          f"{_INSTALL_HINT}") from None
    return ray


@contextmanager
def ray_session(address: str, num_cpus: int | None = None):
    """Connect to (or start) Ray for the block; disconnect afterwards if this call connected.

    A Ray already initialised in this process (a notebook, a test fixture) is used as it is.
    """
    if address not in SPECIAL_ADDRESSES:
        probe(address)  # before importing Ray: an unreachable address fails in seconds
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "configure_logging": False}
    if address == "local":
        kwargs["num_cpus"] = num_cpus
    else:
        kwargs = {"address": address, "log_to_driver": False}
    try:
        ray.init(**kwargs)
    except (ConnectionError, RuntimeError, TimeoutError, ValueError) as exc:
        where = "the running cluster" if address == "auto" else address
        raise ConfigError(f"--ray {address}: cannot connect to {where} ({exc}); start a "
                          f"cluster with 'ray start --head', use '--ray local' for a fresh "
                          f"local instance, or leave --ray out") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def ray_map(fn: Callable, jobs: Iterable, *, retries: int = 2, num_cpus: float = 1,
            setup: Callable[[], None] | None = None) -> Iterator[Outcome]:
    """Run ``fn(job)`` as one Ray task per job (Ray must be connected); yield outcomes as
    tasks finish.

    A task is retried ``retries`` times, on a worker crash and on an exception alike; one
    that still fails yields an Outcome with the error and the others go on. ``setup`` runs in
    the worker before each job (idempotent per-process settings). Leaving the loop early
    (Ctrl-C) cancels the tasks not yet finished.
    """
    import ray

    remote = ray.remote(num_cpus=num_cpus, max_retries=retries,
                        retry_exceptions=True)(_call)
    pending = {remote.remote(fn, job, setup): job for job in jobs}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                job = pending.pop(ref)
                try:
                    yield Outcome(job, ray.get(ref))
                except ray.exceptions.RayError as exc:
                    yield Outcome(job, error=_describe(exc))
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)


def _call(fn: Callable, job, setup: Callable[[], None] | None):
    if setup is not None:
        setup()
    return fn(job)


def _describe(exc: BaseException) -> str:
    """One line for a failed Ray task: the task's own exception where Ray kept it."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}"
    first = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {first[0] if first else ''}"


def attempt(fn: Callable, job) -> Outcome:
    """``fn(job)`` as an Outcome (module-level, so a process pool can send it)."""
    try:
        return Outcome(job, fn(job))
    except Exception as exc:  # noqa: BLE001 - reported per job; the others go on
        last = traceback.extract_tb(exc.__traceback__)[-1:]
        where = f" ({last[0].filename}:{last[0].lineno})" if last else ""
        return Outcome(job, error=f"{type(exc).__name__}: {exc}{where}")


def local_map(fn: Callable, jobs: list, *, workers: int = 1,
              initializer: Callable[[], None] | None = None) -> Iterator[Outcome]:
    """``fn(job)`` for every job in this process (``workers == 1``) or in a spawn pool;
    yield outcomes as jobs finish."""
    import functools
    import multiprocessing as mp

    if workers == 1:
        for job in jobs:
            yield attempt(fn, job)
        return
    with mp.get_context("spawn").Pool(workers, initializer=initializer) as pool:
        yield from pool.imap_unordered(functools.partial(attempt, fn), jobs)
