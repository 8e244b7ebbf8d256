"""How a CPU process runs jaxtissue best, applied only when its owner asks: :func:`configure_cpu`.

Importing jaxtissue changes nothing in the process: not the environment, not the affinity, not
jax's configuration (as with jax, equinox or diffrax, the caller owns the process). The
``jaxtissue`` command and its local process launcher own their processes and call
:func:`configure_cpu` first; a notebook or script that wants the same setting calls it before
its first jax array (after that the backend has read its settings, and the call is refused).

The setting (``threads``; default from ``JAXTISSUE_THREADS``, else ``"auto"``):

- ``"auto"``: **one core, one host device, no intra-op threads**. XLA's CPU runtime hands the
  kernels of one program to the threads of its pool as they become ready; where those threads
  sit on different cores every hand-off wakes a thread on another core, which on a 2-core
  machine cost more than the kernels themselves: the coupled step, the SSA and the mechanics
  ran 1.7-2.6x faster pinned to one core than spread over two (docs/scaling.md). The process
  is pinned to the core of its affinity mask that the fewest other single-core processes are
  pinned to (ties by process id), so that processes started side by side spread over the
  cores; more cores are used by more processes (``--processes N``). No pinning where the
  process has one core or a GPU plugin is installed.
- a positive integer N: N host devices over the cores of the mask (no pinning; what a program
  sharded over host devices needs), through ``jax_num_cpu_devices``.
- ``"xla"``: nothing is changed.

A user's own ``XLA_FLAGS`` always win: where the environment has them, nothing is changed.
:func:`applied` reads back what is in force, for a run's provenance.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import MutableMapping

import jax

from .errors import ParameterError

ENV = "JAXTISSUE_THREADS"
NO_INTRA_OP_THREADS = "--xla_cpu_multi_thread_eigen=false"

# The affinity mask before configure_cpu pinned the process (None: it has not): the cores
# worker processes may be placed on (jaxtissue.devices.launch_local).
_MASK_BEFORE: list[tuple[int, ...] | None] = [None]
# What configure_cpu asked for, if it was called: the setting and the pinned core.
_ASKED: dict = {"threads": None, "pinned_core": None}


def affinity() -> tuple[int, ...]:
    """The cores this process may run on now (its affinity mask where the system has one)."""
    try:
        return tuple(sorted(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return tuple(range(os.cpu_count() or 1))


def allowed_cores() -> tuple[int, ...]:
    """The cores this process could use before :func:`configure_cpu` pinned it (its mask now
    where it was not pinned): where its worker processes may go."""
    return _MASK_BEFORE[0] or affinity()


def cores() -> int:
    """How many cores this process may run on now (so that ``taskset -c 1`` counts one)."""
    return len(affinity())


def threads_setting(threads: str | int | None = None,
                    environ: MutableMapping[str, str] = os.environ) -> str:
    """The setting ``threads`` (None: ``JAXTISSUE_THREADS``, else ``"auto"``) checked and
    normalised: ``"auto"``, ``"xla"`` or a positive integer as text."""
    raw = environ.get(ENV, "auto") if threads is None else threads
    choice = str(raw).strip().lower()
    if isinstance(raw, bool) or not (choice in ("auto", "xla")
                                     or (choice.isdigit() and int(choice) >= 1)):
        name = ENV if threads is None else "threads"
        raise ParameterError(f"{name} must be 'auto', 'xla' or a positive integer, got {raw!r}")
    return choice


def backend_started() -> bool:
    """Whether jax's backend has started (it then keeps the settings it read). jax refuses a
    new ``jax_num_cpu_devices`` once it has; the probe sets another value and restores it."""
    current = jax.config.jax_num_cpu_devices
    try:
        jax.config.update("jax_num_cpu_devices", 2 if current == 1 else 1)
    except RuntimeError:
        return True
    jax.config.update("jax_num_cpu_devices", current)
    return False


def _gpu_plugin() -> bool:
    """Whether a JAX GPU plugin is installed (then the host threads are left alone)."""
    return any(importlib.util.find_spec(name) is not None
               for name in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin",
                            "jax_rocm7_plugin"))


def pinned_elsewhere(allowed, proc: str = "/proc") -> dict[int, int]:
    """How many other processes are pinned to each single core of ``allowed`` (read from the
    ``Cpus_allowed_list`` of every process under ``proc``)."""
    counts = dict.fromkeys(allowed, 0)
    me = os.getpid()
    try:
        names = os.listdir(proc)
    except OSError:
        return counts
    for name in names:
        if not name.isdigit() or int(name) == me:
            continue
        try:
            with open(os.path.join(proc, name, "status")) as f:
                line = next((ln for ln in f if ln.startswith("Cpus_allowed_list:")), "")
        except OSError:
            continue
        value = line.partition(":")[2].strip()
        if value.isdigit() and int(value) in counts:
            counts[int(value)] += 1
    return counts


def choose_core(allowed, pid: int | None = None, proc: str = "/proc") -> int:
    """The core of ``allowed`` with the fewest other single-core processes, ties by ``pid``
    (default this process's id)."""
    counts = pinned_elsewhere(allowed, proc)
    fewest = min(counts.values())
    free = sorted(c for c, n in counts.items() if n == fewest)
    return free[(os.getpid() if pid is None else pid) % len(free)]


def configure_cpu(threads: str | int | None = None, *, pin: bool = True,
                  environ: MutableMapping[str, str] = os.environ) -> dict:
    """Apply the CPU setting ``threads`` (see the module docstring; None: ``JAXTISSUE_THREADS``,
    else ``"auto"``) to this process, before jax's backend starts; returns :func:`applied`.

    ``pin=False``: no pinning (the flags and the device count only). Refused (ParameterError)
    once the backend has started, since it would no longer take effect.
    """
    choice = threads_setting(threads, environ)
    if backend_started():
        raise ParameterError("configure_cpu must be called before jax's backend starts (before "
                             "the first jax array or device query of the process); it has "
                             "started, so the setting would not take effect")
    _ASKED["threads"] = choice
    if choice == "xla" or "XLA_FLAGS" in environ:        # the user's own flags win
        return applied(environ)
    if choice != "auto":
        jax.config.update("jax_num_cpu_devices", int(choice))
    environ["XLA_FLAGS"] = NO_INTRA_OP_THREADS
    if pin and choice == "auto" and cores() > 1 and not _gpu_plugin():
        mask = affinity()
        core = choose_core(mask)
        os.sched_setaffinity(0, {core})
        _MASK_BEFORE[0], _ASKED["pinned_core"] = mask, core
    return applied(environ)


def applied(environ: MutableMapping[str, str] = os.environ) -> dict:
    """What is in force, read back from the process and jax (not what was asked for): the
    setting asked of :func:`configure_cpu` (None: never called), the ``XLA_FLAGS`` of the
    environment, whether intra-op threads are off, jax's ``jax_num_cpu_devices`` (-1: jax's
    default) and the cores of the affinity mask."""
    flags = environ.get("XLA_FLAGS")
    return {"configured": _ASKED["threads"], "xla_flags": flags,
            "intra_op_threads": not (flags and NO_INTRA_OP_THREADS in flags),
            "num_cpu_devices": jax.config.jax_num_cpu_devices,
            "affinity": list(affinity()), "pinned_core": _ASKED["pinned_core"]}
