"""Host-side helpers shared by the chunked drivers: progress display.

Long runs are driven in chunks: a jitted function advances k steps, the host loop shows
progress, checks overflow flags and saves snapshots between chunks (STYLE.md, practice 4).
"""

from __future__ import annotations

import sys
from typing import Iterable, Iterator, TypeVar

T = TypeVar("T")


def progress(iterable: Iterable[T], total: int | None = None, desc: str = "",
             enabled: bool | None = None) -> Iterator[T]:
    """Iterate with a tqdm progress bar on stderr.

    ``enabled=None`` shows the bar only when there is more than one item and stderr is a
    terminal (so logs and CI output stay clean); True or False force it.
    """
    if enabled is None:
        enabled = (total is None or total > 1) and sys.stderr.isatty()
    if not enabled:
        yield from iterable
        return
    from tqdm.auto import tqdm

    yield from tqdm(iterable, total=total, desc=desc, leave=False, file=sys.stderr)
