"""``python -m services.memory.lite_server [--stock-search] [--blas-threads N] server ...``.

The stock ``milvus-lite`` command line, with BLAS limited to ``--blas-threads`` (setting
``milvus_lite_blas_threads``; 0, the default, leaves the BLAS default) and two things first:
:mod:`services.memory.lite_sidecars` (an index sidecar a crash cut short is rebuilt instead of
making the collection unloadable) and, unless ``--stock-search`` (setting
``milvus_lite_fast_search=false``), :mod:`services.memory.lite_search`'s vectorised search and
query path (which keeps the stock one on an unchecked release).
"""

from __future__ import annotations

import logging
import sys

from milvus_lite.cmdline import main as milvus_lite_main

from services.memory import lite_search, lite_sidecars

STOCK_SEARCH_FLAG = "--stock-search"
BLAS_THREADS_FLAG = "--blas-threads"


def limit_blas(args: list[str]) -> tuple[list[str], int]:
    """Apply ``--blas-threads N`` to this process (0 or absent: the BLAS default); args less it.

    A search is one matrix-vector product over every row. A BLAS thread per core makes one
    search faster on an idle host, but its helpers spin on the cores the API and the workers
    need: on 2 busy cores a top-5 search over 10^5 rows cost 40-49 server CPU-ms on the
    default against 16-18 ms on one thread, and more wall time too (docs/operations.md).
    """
    n = 0
    if BLAS_THREADS_FLAG in args:
        i = args.index(BLAS_THREADS_FLAG)
        n = int(args[i + 1])
        del args[i : i + 2]
    if n > 0:
        import numpy  # noqa: F401  (loads the BLAS: a limit reaches only libraries loaded)
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=n, user_api="blas")
    return args, n


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    args = list(sys.argv[1:] if argv is None else argv)
    stock = STOCK_SEARCH_FLAG in args
    if stock:
        args.remove(STOCK_SEARCH_FLAG)
    args, _ = limit_blas(args)
    lite_sidecars.install()
    if not stock and lite_search.install():
        logging.getLogger(__name__).info(
            "milvus-lite %s with the vectorised search executor", lite_search.milvus_lite_release()
        )
    return milvus_lite_main(args)


if __name__ == "__main__":
    sys.exit(main())
