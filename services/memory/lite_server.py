"""``python -m services.memory.lite_server [--stock-search] server --data-dir DIR --port N``.

The stock ``milvus-lite`` command line, with two things installed first:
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


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    args = list(sys.argv[1:] if argv is None else argv)
    stock = STOCK_SEARCH_FLAG in args
    if stock:
        args.remove(STOCK_SEARCH_FLAG)
    lite_sidecars.install()
    if not stock and lite_search.install():
        logging.getLogger(__name__).info(
            "milvus-lite %s with the vectorised search executor", lite_search.milvus_lite_release()
        )
    return milvus_lite_main(args)


if __name__ == "__main__":
    sys.exit(main())
