"""XLA's CPU threads and host devices, chosen before JAX starts its backend.

Imported first by ``jaxtissue/__init__.py``. JAX reads ``XLA_FLAGS`` once, when its backend
starts (at the first array or device query), so the defaults are written into the environment
here, and only where the user has not set ``XLA_FLAGS`` (a user's own flags always win; so
does a backend started before jaxtissue was imported, which then keeps what it read).

The default, on a machine where this process may run on C > 1 cores: one host device per core
(``--xla_force_host_platform_device_count=C``), over which jaxtissue shards its batches
(:mod:`jaxtissue.devices`), and no intra-op threading within a device
(``--xla_cpu_multi_thread_eigen=false``): at the sizes of the paper's runs XLA's intra-op
threads cost more than they give (README, "Running bigger", has the measurements). Only XLA's
CPU backend reads these flags; a GPU is used as before.

``JAXTISSUE_THREADS`` overrides the default: ``xla`` leaves XLA's own defaults (nothing is
set), a positive integer N asks for N host devices, ``auto`` (or unset) is the default above.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

from .errors import ParameterError

ENV = "JAXTISSUE_THREADS"


def cores() -> int:
    """Cores this process may run on (its affinity mask where the system has one, so that
    ``taskset -c 1`` counts one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def default_flags(environ: MutableMapping[str, str]) -> str | None:
    """The ``XLA_FLAGS`` jaxtissue would set under ``environ``, or None where it sets none."""
    choice = environ.get(ENV, "auto").strip().lower()
    if choice == "xla":
        return None
    if choice == "auto":
        n = cores()
    elif choice.isdigit() and int(choice) >= 1:
        n = int(choice)
    else:
        raise ParameterError(f"{ENV} must be 'auto', 'xla' or a positive integer, got "
                         f"{environ[ENV]!r}")
    flags = ["--xla_cpu_multi_thread_eigen=false"]
    if n > 1:
        flags.insert(0, f"--xla_force_host_platform_device_count={n}")
    return " ".join(flags)


def apply(environ: MutableMapping[str, str] = os.environ) -> str | None:
    """Set ``XLA_FLAGS`` to :func:`default_flags` unless the user set it; return what was set."""
    if "XLA_FLAGS" in environ:
        return None
    flags = default_flags(environ)
    if flags is not None:
        environ["XLA_FLAGS"] = flags
    return flags


apply()
