"""XLA's CPU threads, host devices and this process's core, chosen before JAX starts its backend.

Imported first by ``jaxtissue/__init__.py``. JAX reads ``XLA_FLAGS`` once, when its backend
starts (at the first array or device query), so the defaults are written into the environment
here, and only where the user has not set ``XLA_FLAGS`` (a user's own flags always win; so
does a backend started before jaxtissue was imported, which then keeps what it read).

The default (``JAXTISSUE_THREADS=auto`` or unset), on a machine where this process may run on
more than one core and no GPU plugin is installed: **one core, one host device, no intra-op
threads** (``--xla_cpu_multi_thread_eigen=false``, and the process pinned to one core of its
affinity mask). XLA's CPU runtime hands the kernels of one program to the threads of its pool
as they become ready; where those threads sit on different cores every hand-off wakes a thread
on another core, which on the 2-core machine of the README's tables costs more than the
kernels themselves: the coupled step, the SSA and the mechanics ran 1.7-2.6x faster pinned to
one core than spread over two (README, "Running bigger"). More cores are used by more
processes, one per core (``jaxtissue spectrum|sweep --processes N``, or ``--num-processes``
over hosts), each pinned to its own core.

The core is the one of the mask that the fewest other single-core processes are pinned to (ties
by process id), so that runs started side by side (test workers, a sweep split over processes)
spread over the cores.

``JAXTISSUE_THREADS`` overrides the default: ``xla`` leaves XLA and the affinity alone, a
positive integer N asks for N host devices over the cores of the mask (no pinning; what a
program sharded over host devices needs), ``auto`` is the default above.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import MutableMapping

from .errors import ParameterError

ENV = "JAXTISSUE_THREADS"

# The affinity mask this process had when jaxtissue was imported, before any pinning: where
# worker processes may be placed (jaxtissue.devices.launch_local).
try:
    ALLOWED: tuple[int, ...] = tuple(sorted(os.sched_getaffinity(0)))
except AttributeError:  # not on Linux
    ALLOWED = tuple(range(os.cpu_count() or 1))

# What apply() did at import: the setting, the flags it wrote (None: none) and the core the
# process was pinned to (None: not pinned). Recorded in the commands' run.json.
SETTING: dict = {"threads": None, "xla_flags": None, "pinned_core": None}

# The ParameterError a bad JAXTISSUE_THREADS gave at import, or None. The import itself does
# not fail on it: an exception raised while the package is imported reaches the user as a
# traceback before the command line can report it. XLA is then left alone, the setting is
# recorded as ignored (run.json's provenance), and check_setting() raises it; the command
# line calls that first and refuses to run with one line.
ERROR: ParameterError | None = None


def cores() -> int:
    """Cores this process may run on now (its affinity mask where the system has one, so that
    ``taskset -c 1`` counts one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _choice(environ: MutableMapping[str, str]) -> str:
    choice = environ.get(ENV, "auto").strip().lower()
    if choice in ("auto", "xla") or (choice.isdigit() and int(choice) >= 1):
        return choice
    raise ParameterError(f"{ENV} must be 'auto', 'xla' or a positive integer, got "
                         f"{environ[ENV]!r}")


def default_flags(environ: MutableMapping[str, str]) -> str | None:
    """The ``XLA_FLAGS`` jaxtissue would set under ``environ``, or None where it sets none."""
    choice = _choice(environ)
    if choice == "xla":
        return None
    flags = ["--xla_cpu_multi_thread_eigen=false"]
    if choice != "auto" and int(choice) > 1:
        flags.insert(0, f"--xla_force_host_platform_device_count={int(choice)}")
    return " ".join(flags)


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


def apply(environ: MutableMapping[str, str] = os.environ, pin: bool = True) -> str | None:
    """Set ``XLA_FLAGS`` to :func:`default_flags` unless the user set it and, under ``auto``,
    pin this process to one core (``pin=False``: flags only); return the flags set."""
    if "XLA_FLAGS" in environ:
        SETTING["threads"] = "XLA_FLAGS set before import"
        return None
    choice = _choice(environ)
    flags = default_flags(environ)
    if flags is not None:
        environ["XLA_FLAGS"] = flags
    if pin and choice == "auto" and cores() > 1 and not _gpu_plugin():
        core = choose_core(sorted(os.sched_getaffinity(0)))
        os.sched_setaffinity(0, {core})
        SETTING["pinned_core"] = core
    SETTING.update(threads=choice, xla_flags=flags)
    return flags


def check_setting() -> None:
    """Raise the ParameterError that ``JAXTISSUE_THREADS`` gave at import, if any."""
    if ERROR is not None:
        raise ERROR


try:
    apply()
except ParameterError as err:
    ERROR = err
    SETTING["threads"] = f"invalid, ignored: {err}"
