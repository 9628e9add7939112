"""``laqa ask``: one question to a running stack (``--url``) or to a data directory's memory.

With ``--data-dir`` the command needs no running API: it reads the directory's ``stack.json``
(written by ``laqa demo``) or LAQA settings, attaches to that directory's Milvus Lite server if
one listens, or starts one in-process for the duration of the question, and runs the same
service code as ``POST /ask``. ``--json`` prints exactly the ``/ask`` response body.
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from services.errors import AppError, BackendUnavailable


def _request(
    question: str,
    coordinate_frame: str | None,
    top_k: int | None,
    max_rounds: int | None,
    memory_version: int | None,
    uav_ids: list[str] | None,
    t0: float | None,
    t1: float | None,
    backend: str | None,
) -> dict[str, Any]:
    body: dict[str, Any] = {"question": question}
    for key, value in (
        ("coordinate_frame", coordinate_frame),
        ("top_k", top_k),
        ("max_rounds", max_rounds),
        ("memory_version", memory_version),
        ("uav_ids", uav_ids or None),
        ("backend", backend),
    ):
        if value is not None:
            body[key] = value
    if t0 is not None or t1 is not None:
        body["time_window"] = [t0 if t0 is not None else -1e18, t1 if t1 is not None else 1e18]
    return body


def data_dir_settings(data_dir: Path) -> Any:
    """Settings for the stack a demo (or ``laqa up``) left in ``data_dir``: its config file,
    and its ``stack.json`` resolved against ``data_dir`` (a copied directory stays a copy)."""
    from cli.datadir import activate

    return activate(data_dir, export=False)


@contextlib.contextmanager
def attached_milvus(settings: Any) -> Iterator[str]:
    """The URI of this data dir's Milvus: the running server, or one started for this call."""
    from services.memory.server import MilvusLiteServer, free_port, port_open
    from services.stackstate import read_state

    state = read_state(settings.data_dir)
    own = state is None or state.own  # a copy never attaches to the original's server
    if not settings.embedded_milvus or (own and port_open("127.0.0.1", settings.milvus_port)):
        yield settings.milvus_uri
        return
    milvus_dir = settings.milvus_data_dir
    if not milvus_dir.exists():
        raise BackendUnavailable(
            f"no memory in {settings.data_dir} (no {milvus_dir}); run `laqa demo` or `laqa up`",
            details={"backend": "milvus"},
        )
    server = MilvusLiteServer(
        data_dir=milvus_dir, port=free_port(), fast_search=settings.milvus_lite_fast_search,
        blas_threads=settings.milvus_lite_blas_threads,
    )  # fmt: skip
    try:
        server.start(log_path=settings.data_dir / "milvus-ask.log")
    except (RuntimeError, TimeoutError) as exc:
        raise BackendUnavailable(
            f"could not start Milvus Lite on {milvus_dir} (is another server holding it? pass "
            f"its URI in LAQA_MILVUS_URI): {exc}",
            details={"backend": "milvus"},
        ) from exc
    try:
        yield server.uri
    finally:
        server.stop()


def ask_local(data_dir: Path, body: dict[str, Any]) -> dict[str, Any]:
    """Answer ``body`` against the memory in ``data_dir`` in this process."""
    from services.db.migrate import upgrade
    from services.db.session import make_engine, session_scope
    from services.embedding import get_embedder
    from services.memory.client import connect
    from services.memory.store import MemoryStore
    from services.qa import service
    from services.qa.schemas import AskRequest

    settings = data_dir_settings(data_dir)
    try:
        request = AskRequest.model_validate(body)
    except ValueError as exc:
        from services.errors import InvalidInput

        raise InvalidInput(str(exc).splitlines()[-1] if str(exc) else "invalid input") from exc
    with attached_milvus(settings) as uri:
        settings = settings.model_copy(update={"milvus_uri": uri})
        embedder = get_embedder(settings)
        store = MemoryStore(
            connect(settings, uri=uri), dim=embedder.dim, prefix=settings.milvus_collection_prefix
        )
        # A Milvus Lite server started on a data dir holds its collections released: load them
        # before the first search (else pymilvus logs a scary error before the store reloads).
        store.ensure_collections()
        upgrade(settings.database_url)  # the asks table, if this directory predates it
        with session_scope(make_engine(settings.database_url)) as session:
            read = service.ask(
                session, store=store, embedder=embedder, settings=settings, request=request
            )
    return read.model_dump(mode="json")


def ask_http(url: str, body: dict[str, Any], timeout_s: float, api_key: str = "") -> dict[str, Any]:
    """POST ``body`` to ``{url}/ask``; errors come back as AppErrors with the server's message.

    ``api_key`` (default ``LAQA_API_KEY``) is sent as a bearer token: a stack with auth on
    answers 401 without one (``--data-dir`` needs none: it reads the directory itself).
    """
    import httpx

    headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
    try:
        resp = httpx.post(f"{url.rstrip('/')}/ask", json=body, timeout=timeout_s, headers=headers)
    except httpx.HTTPError as exc:
        raise BackendUnavailable(
            f"LAQA at {url} is unreachable ({exc}); start it with `laqa up` or pass --data-dir",
            details={"url": url},
        ) from exc
    if resp.status_code >= 400:
        try:
            err = resp.json()["error"]
        except (ValueError, KeyError, TypeError):
            err = {"code": "http_error", "message": resp.text[:500]}
        exc = AppError(str(err.get("message")), details=err.get("details"))
        exc.status_code, exc.code = resp.status_code, str(err.get("code"))
        raise exc
    return resp.json()


def _print_pretty(body: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(f"[bold]{body['answer']}[/bold]")
    console.print(
        f"type={body['type']}  position={body.get('position')} "
        f"({body.get('position_source')}, frame {body.get('coordinate_frame')})  "
        f"time={body.get('time')}  uavs={body.get('uav_ids')}  rounds={body.get('rounds')}  "
        f"{body.get('latency_ms')} ms"
    )
    if body.get("evidence"):
        table = Table("memory id", "uav", "time (s)", "x, y, z", "score", "caption")
        for ev in body["evidence"][:10]:
            xyz = ", ".join(f"{v:.1f}" for v in ev["pose"][:3])
            table.add_row(
                str(ev["memory_id"]), ev["uav_id"], f"{ev['time']:.1f}", xyz,
                f"{ev['score']:.3f}", ev["caption"][:80],
            )  # fmt: skip
        console.print(table)


def register(app: typer.Typer) -> None:
    @app.command("ask")
    def ask(
        question: Annotated[str, typer.Argument(help="The question, in natural language.")],
        as_json: Annotated[
            bool, typer.Option("--json", help="Print the /ask response JSON on stdout.")
        ] = False,
        url: Annotated[
            str | None, typer.Option("--url", help="Base URL of a running stack.")
        ] = None,
        data_dir: Annotated[
            Path | None,
            typer.Option(
                "--data-dir",
                help="Answer from the memory in this data directory, in process (no API needed).",
            ),
        ] = None,
        coordinate_frame: Annotated[str | None, typer.Option("--frame")] = None,
        top_k: Annotated[int | None, typer.Option("--top-k")] = None,
        max_rounds: Annotated[int | None, typer.Option("--max-rounds")] = None,
        memory_version: Annotated[int | None, typer.Option("--memory-version")] = None,
        uav_ids: Annotated[list[str] | None, typer.Option("--uav", help="Repeatable.")] = None,
        t0: Annotated[float | None, typer.Option("--t0", help="Time window start (s).")] = None,
        t1: Annotated[float | None, typer.Option("--t1", help="Time window end (s).")] = None,
        backend: Annotated[str | None, typer.Option("--backend")] = None,
    ) -> None:
        """Ask the memory a question (a running stack, or a data directory's memory)."""
        from cli.datadir import activate
        from services.config import get_settings

        body = _request(
            question, coordinate_frame, top_k, max_rounds, memory_version, uav_ids, t0, t1,
            backend,
        )  # fmt: skip
        try:
            if data_dir is not None:
                result = ask_local(data_dir.expanduser(), body)
            else:  # the stack of LAQA_DATA_DIR (its port), unless --url names one
                settings = get_settings() if url else activate(None, export=False)
                result = ask_http(
                    url or settings.qa_url, body, settings.http_timeout_s + 60, settings.api_key
                )
        except AppError as exc:
            error = {"error": {"code": exc.code, "message": exc.message, "details": exc.details}}
            if as_json:
                typer.echo(json.dumps(error))
            else:
                typer.echo(f"error ({exc.code}): {exc.message}", err=True)
            raise typer.Exit(1 if exc.status_code < 500 else 2) from None
        if as_json:
            sys.stdout.write(json.dumps(result) + "\n")
        else:
            _print_pretty(result)
