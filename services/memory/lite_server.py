"""``python -m services.memory.lite_server server --data-dir DIR --port N``: Milvus Lite, faster.

The stock ``milvus-lite`` command line with :mod:`services.memory.lite_search`'s vectorised
search executor installed first (it keeps the stock one on an unchecked release). Set
``LAQA_MILVUS_LITE_FAST_SEARCH=false`` to run the stock server instead.
"""

from __future__ import annotations

import logging
import sys

from milvus_lite.cmdline import main as milvus_lite_main

from services.memory import lite_search


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if lite_search.install():
        logging.getLogger(__name__).info(
            "milvus-lite %s with the vectorised search executor", lite_search.milvus_lite_release()
        )
    return milvus_lite_main(argv)


if __name__ == "__main__":
    sys.exit(main())
