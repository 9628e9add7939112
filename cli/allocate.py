"""``laqa allocate``: solve one allocation request from a JSON file and print the response JSON.

In process by default (no running stack needed); with ``--url`` the request goes to a running
allocation service instead. Either way stdout carries exactly the response JSON, so fleet
scripts can pipe it; errors go to stderr with a non-zero exit code.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("allocate")
    def allocate_cmd(
        input: Path = typer.Option(..., "--input", "-i", help="Request JSON file ('-' = stdin)."),
        as_json: bool = typer.Option(False, "--json", help="Print the response JSON only."),
        url: str = typer.Option("", "--url", help="Send to a running service at this base URL."),
        endpoint: str = typer.Option(
            "allocate", "--endpoint", help="allocate | power | region (the POST route to use)."
        ),
        solver: str = typer.Option(
            "", "--solver", help="Solver name; replaces the request's `solver` field."
        ),
    ) -> None:
        """Choose which UAVs upload and at what power, for the request in FILE."""
        raw = sys.stdin.read() if str(input) == "-" else input.read_text()
        try:
            payload = json.loads(raw)
        except json.JSONDecodeError as exc:
            typer.echo(f"error: {input}: not valid JSON: {exc}", err=True)
            raise typer.Exit(2) from None
        if solver:
            if not isinstance(payload, dict):
                typer.echo(f"error: {input}: the request must be a JSON object", err=True)
                raise typer.Exit(2)
            payload["solver"] = solver
        route = {"allocate": "/allocate", "power": "/allocate/power", "region": "/allocate/region"}
        if endpoint not in route:
            typer.echo(f"error: --endpoint must be one of {sorted(route)}", err=True)
            raise typer.Exit(2)
        if url:
            import httpx

            resp = httpx.post(url.rstrip("/") + route[endpoint], json=payload, timeout=120.0)
            if resp.status_code >= 400:
                typer.echo(resp.text, err=True)
                raise typer.Exit(1)
            body = resp.json()
        else:
            body = _solve_local(payload, endpoint)
        if as_json:
            typer.echo(json.dumps(body))
            return
        _print_table(body)


def _solve_local(payload: dict, endpoint: str) -> dict:
    from pydantic import ValidationError

    from services.allocation import service
    from services.allocation.schemas import AllocateRequest, PowerRequest, RegionRequest
    from services.config import get_settings
    from services.errors import AppError

    model, fn = {
        "allocate": (AllocateRequest, service.allocate),
        "power": (PowerRequest, service.allocate_power),
        "region": (RegionRequest, service.allocate_region),
    }[endpoint]
    try:
        result = fn(model.model_validate(payload), get_settings())
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        typer.echo(f"error: {where}: {first['msg']}", err=True)
        raise typer.Exit(1) from None
    except AppError as exc:
        typer.echo(f"error: {exc.message}", err=True)
        raise typer.Exit(1) from None
    return result.model_dump(mode="json")


def _print_table(body: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    if "points" in body:
        table = Table("μ", "selected", "Σ η·QoM", "sum rate (Mbit/s)")
        for p in body["points"]:
            table.add_row(
                f"{p['mu']:.2f}",
                ", ".join(p["selected"]) or "—",
                f"{p['objective']:.3f}",
                f"{p['sum_rate_bps'] / 1e6:.2f}",
            )
        console.print(table)
        return
    table = Table("UAV", "selected", "power (mW)", "rate (Mbit/s)", "upload (s)")
    for uid, p in body["power_w"].items():
        up = body["upload_time_s"].get(uid)
        table.add_row(
            uid,
            "yes" if uid in body["selected"] else "",
            f"{p * 1e3:.3f}",
            f"{body['rate_bps'][uid] / 1e6:.2f}",
            "" if up is None else f"{up:.1f}",
        )
    console.print(table)
    console.print(
        f"solver {body['solver']}: objective {body['objective']:.4f}, feasible "
        f"{body['feasible']}, {body['solve_time_s'] * 1e3:.1f} ms"
    )
    for w in body.get("warnings", []):
        console.print(f"[yellow]warning:[/] {w}")
