"""Index sidecars a crash cut short are rebuilt, not fatal, in the embedded Milvus Lite server.

Why: Milvus Lite 3.2 writes each sealed segment's index (``*.idx``, e.g. an ``np.save`` of the
vectors for a FLAT index) straight to its final path, in the background after a flush. A
server stopped or killed mid-write leaves a truncated file, and from then on every
``load_collection`` fails ("Failed to read all data for array ... file seems not fully
written?") although the segment data itself is intact: the memory becomes unreadable until
someone deletes the file by hand. Seen here when a test stopped the server right after an
upsert.

An index sidecar is derived data, rebuilt from the segment's own vectors whenever it is
missing. So :func:`install` wraps the segment's build-or-load: if loading an existing sidecar
fails, the file is removed (logged) and the stock code builds and saves it again. Nothing
else changes; a failure that is not about a readable sidecar still raises.
"""

from __future__ import annotations

import functools
import logging
import os
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)


def _rebuilding(build_or_load: Callable[..., None], *, scalar: bool) -> Callable[..., None]:
    @functools.wraps(build_or_load)
    def wrapper(self: Any, spec: Any, index_dir: str, *args: Any, **kwargs: Any) -> None:
        try:
            return build_or_load(self, spec, index_dir, *args, **kwargs)
        except Exception as exc:
            path = self.index_file_path(index_dir, spec.index_type, spec.field_name, scalar=scalar)
            if not os.path.exists(path):
                raise  # not a sidecar problem
            log.warning("index sidecar %s is unreadable (%s); rebuilding it", path, exc)
            os.remove(path)
            return build_or_load(self, spec, index_dir, *args, **kwargs)

    wrapper.__laqa_rebuilding__ = True  # type: ignore[attr-defined]
    return wrapper


def install() -> bool:
    """Wrap ``Segment.build_or_load_index`` / ``build_or_load_scalar_index`` (idempotent)."""
    from milvus_lite.storage.segment import Segment

    if getattr(Segment.build_or_load_index, "__laqa_rebuilding__", False):
        return True
    Segment.build_or_load_index = _rebuilding(Segment.build_or_load_index, scalar=False)
    Segment.build_or_load_scalar_index = _rebuilding(
        Segment.build_or_load_scalar_index, scalar=True
    )
    return True
