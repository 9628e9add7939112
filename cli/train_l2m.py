"""``laqa train-l2m``: reproduce the shipped L2M weights (or train new ones) with progress bars.

Same seed and instance count → the same Town04 instances, the same PSO labels and the same
weights file as ``services/allocation/weights/l2m_k10.pt`` (whose JSON card records them).
"""

from __future__ import annotations

import json
from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("train-l2m")
    def train_l2m_cmd(
        instances: int = typer.Option(4000, "--instances", min=1, help="Training instances."),
        k: int = typer.Option(10, "--k", min=1, help="UAVs per training instance."),
        seed: int = typer.Option(0, "--seed", help="Seed of instances, init and batch order."),
        out: Path = typer.Option(
            Path("l2m_k10.pt"), "--out", help="Weights file to write (+ a .json model card)."
        ),
        label_solver: str = typer.Option(
            "pso", "--label-solver", help="Solver whose decisions are the labels: pso | exact."
        ),
        epochs: int = typer.Option(60, "--epochs", min=1, help="Training epochs."),
        validation: int = typer.Option(
            200, "--validation", min=0, help="Fresh instances to check against exact (0: skip)."
        ),
    ) -> None:
        """Train L2M on Town04 instances labelled by PSO, and save weights + model card."""
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        from services.allocation.learned.training import train_l2m
        from services.errors import AppError

        console = Console(stderr=True)
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
        ) as bar:
            t_label = bar.add_task(f"labels ({label_solver})", total=instances, info="")
            t_epoch = bar.add_task("epochs", total=epochs, info="")

            def on_label(done: int, total: int) -> None:
                bar.update(t_label, completed=done)

            def on_epoch(done: int, total: int, loss: float) -> None:
                bar.update(t_epoch, completed=done, info=f"loss {loss:.4f}")

            try:
                result = train_l2m(
                    n_instances=instances,
                    k=k,
                    seed=seed,
                    out=out,
                    label_solver=label_solver,
                    n_validation=validation,
                    estimator={"epochs": epochs},
                    on_label=on_label,
                    on_epoch=on_epoch,
                )
            except AppError as exc:
                console.print(f"[red]error:[/red] {exc.message}")
                raise typer.Exit(2) from None
        console.print(f"wrote {result.path} and {Path(str(result.path)).with_suffix('.json')}")
        typer.echo(json.dumps(result.card, indent=2, sort_keys=True))

    @app.command("train-dqn")
    def train_dqn_cmd(
        episodes: int = typer.Option(2000, "--episodes", min=1, help="Training episodes."),
        k: int = typer.Option(10, "--k", min=1, help="UAVs per training instance."),
        seed: int = typer.Option(0, "--seed", help="Seed of instances, init and exploration."),
        out: Path = typer.Option(Path("dqn_k10.pt"), "--out", help="Weights file to write."),
        max_train_s: float = typer.Option(
            240.0, "--max-train-s", min=1.0, help="CPU-time cap on training."
        ),
        validation: int = typer.Option(200, "--validation", min=0, help="Check vs exact."),
    ) -> None:
        """Train the DQN baseline (reward only, feasibility mask), save weights + card."""
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        from services.allocation.learned.training import train_dqn
        from services.errors import AppError

        console = Console(stderr=True)
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            console=console,
        ) as bar:
            task = bar.add_task("episodes", total=episodes, info="")

            def on_episode(done: int, total: int, mean_return: float) -> None:
                bar.update(task, completed=done, info=f"return {mean_return:.3f}")

            try:
                result = train_dqn(
                    episodes=episodes,
                    k=k,
                    seed=seed,
                    out=out,
                    n_validation=validation,
                    max_train_s=max_train_s,
                    on_episode=on_episode,
                )
            except AppError as exc:
                console.print(f"[red]error:[/red] {exc.message}")
                raise typer.Exit(2) from None
        console.print(f"wrote {result.path}")
        typer.echo(json.dumps(result.card, indent=2, sort_keys=True))
