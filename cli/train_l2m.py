"""``laqa train-l2m`` / ``laqa train-dqn``: reproduce the shipped learned-solver weights (or train
new ones) with progress bars.

Same seed and instance count → the same Town04 instances, the same PSO labels and the same
weights file as ``services/allocation/weights/l2m_k10.pt`` (whose JSON card records them).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer


@contextmanager
def _training_bars(*, remaining: bool) -> Iterator[tuple[Any, Any]]:
    """(console, progress) for one training run; an ``AppError`` inside ends it with exit 2."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from services.errors import AppError

    console = Console(stderr=True)
    columns = [
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
    ]
    if remaining:
        columns.append(TimeRemainingColumn())
    try:
        with Progress(*columns, console=console) as bar:
            yield console, bar
    except AppError as exc:
        console.print(f"[red]error:[/red] {exc.message}")
        raise typer.Exit(2) from None


def _print_card(card: dict[str, Any]) -> None:
    typer.echo(json.dumps(card, indent=2, sort_keys=True))


def _bar_callback(bar: Any, task: Any, info: Callable[[float], str]) -> Callable[..., None]:
    """A ``(done, total, value)`` progress callback that moves ``task`` and shows ``info``."""

    def update(done: int, total: int, value: float) -> None:
        bar.update(task, completed=done, info=info(value))

    return update


def register(app: typer.Typer) -> None:
    @app.command("train-l2m")
    def train_l2m_cmd(
        model: str = typer.Option(
            "paper",
            "--model",
            help="paper: the paper's L2M (weights/l2m_k10.pt); set: the permutation-invariant "
            "set-encoder L2M trained on a family mixture (weights/l2m_set.npz, NumPy).",
        ),
        instances: int = typer.Option(
            4000, "--instances", min=1, help="Training instances (--model set: per K, 300)."
        ),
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
        """Train L2M (the paper's, or the set encoder on mixed families); save weights + card."""
        from services.allocation.learned.training import train_l2m

        if model == "set":
            _train_set(instances, seed, out, epochs)
            return
        if model != "paper":
            typer.echo(f"error: --model must be 'paper' or 'set', got {model!r}", err=True)
            raise typer.Exit(2)
        with _training_bars(remaining=True) as (console, bar):
            t_label = bar.add_task(f"labels ({label_solver})", total=instances, info="")
            t_epoch = bar.add_task("epochs", total=epochs, info="")

            def on_label(done: int, total: int) -> None:
                bar.update(t_label, completed=done)

            result = train_l2m(
                n_instances=instances,
                k=k,
                seed=seed,
                out=out,
                label_solver=label_solver,
                n_validation=validation,
                estimator={"epochs": epochs},
                on_label=on_label,
                on_epoch=_bar_callback(bar, t_epoch, lambda loss: f"loss {loss:.4f}"),
            )
        console.print(f"wrote {result.path} and {Path(str(result.path)).with_suffix('.json')}")
        _print_card(result.card)

    def _train_set(instances: int, seed: int, out: Path, epochs: int) -> None:
        """``--model set``: the family mixture, exact / certified-auto labels, set encoder."""
        from services.allocation.learned.training import train_l2m_set

        n_per_k = 300 if instances == 4000 else instances  # 4000 is the paper model's default
        n_epochs = 40 if epochs == 60 else epochs
        # set-L2M's weights are a NumPy .npz (serving never imports torch), whatever --out ends in
        path = Path("l2m_set.npz") if out == Path("l2m_k10.pt") else out.with_suffix(".npz")
        with _training_bars(remaining=True) as (console, bar):
            t_label = bar.add_task("labels (exact / auto)", total=None, info="")
            t_epoch = bar.add_task("epochs", total=n_epochs, info="")
            result = train_l2m_set(
                n_per_k=n_per_k,
                n_per_big_k=max(1, n_per_k // 5),
                seed=seed,
                out=path,
                estimator={"epochs": n_epochs},
                on_label=lambda done, total: bar.update(t_label, completed=done, total=total),
                on_epoch=_bar_callback(bar, t_epoch, lambda loss: f"loss {loss:.4f}"),
            )
        console.print(f"wrote {result.path} and {Path(str(result.path)).with_suffix('.json')}")
        _print_card(result.card)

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
        from services.allocation.learned.training import train_dqn

        with _training_bars(remaining=False) as (console, bar):
            task = bar.add_task("episodes", total=episodes, info="")
            result = train_dqn(
                episodes=episodes,
                k=k,
                seed=seed,
                out=out,
                n_validation=validation,
                max_train_s=max_train_s,
                on_episode=_bar_callback(bar, task, lambda ret: f"return {ret:.3f}"),
            )
        console.print(f"wrote {result.path}")
        _print_card(result.card)
