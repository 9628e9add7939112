"""``laqa import tum|colmap|csv``: turn a real flight log (images + poses) into a scenario."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("import")
    def import_cmd(
        fmt: str = typer.Argument(..., metavar="FORMAT", help="tum | colmap | csv"),
        images: Path = typer.Option(..., "--images", help="Folder of images."),
        poses: Path = typer.Option(
            ..., "--poses", help="TUM trajectory, COLMAP images.txt, or CSV file."
        ),
        out: Path = typer.Option(..., "--out", "-o", help="Output scenario directory (new)."),
        uav: str = typer.Option("uav-01", "--uav", help="UAV id (COLMAP: folder names win)."),
        fps: float = typer.Option(10.0, "--fps", help="COLMAP only: frame rate for timestamps."),
        max_dt: float = typer.Option(
            0.05, "--max-dt", help="TUM only: max image/pose time difference [s]."
        ),
        fov: float = typer.Option(90.0, "--fov", help="Horizontal field of view [deg]."),
    ) -> None:
        """Import images plus poses into the scenario format (captions null)."""
        from rich.console import Console

        from services.errors import AppError
        from services.simulator.importers import import_flight_log

        console = Console(stderr=True)
        with console.status(f"importing {fmt} log"):
            try:
                rep = import_flight_log(
                    fmt, images, poses, out, uav_id=uav, fps=fps, max_dt_s=max_dt, fov_deg=fov
                )
            except AppError as exc:
                typer.echo(f"error: {exc.message}", err=True)
                raise typer.Exit(2) from None
        typer.echo(f"imported {rep.n_frames} frames for {', '.join(rep.uav_ids)} -> {out}")
        if rep.skipped:
            typer.echo(f"skipped {len(rep.skipped)}:")
            for item, reason in rep.skipped:
                typer.echo(f"  {item}: {reason}")
