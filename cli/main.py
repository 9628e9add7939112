"""Entry point of the ``laqa`` command.

Each command lives in its own module ``cli/<name>.py`` exposing ``register(app)``; this file only
assembles them, so command groups can be added without touching each other.
"""

from __future__ import annotations

import importlib
import os

import typer

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

app = typer.Typer(
    name="laqa",
    help="LAQA: low-altitude question answering with multi-agent memory aggregation.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@app.callback()
def main() -> None:
    """LAQA: low-altitude question answering with multi-agent memory aggregation."""


@app.command("version")
def version() -> None:
    """Print the LAQA version."""
    from api.app_factory import VERSION

    typer.echo(VERSION)


COMMAND_MODULES = (
    "datadir",
    "up",
    "status",
    "simulate",
    "import_",
    "allocate",
    "train_l2m",
    "ask",
    "exam",
    "demo",
    "bench",
    "keys",
    "doctor",
    "objects",
    "memory",
)

for _name in COMMAND_MODULES:
    try:
        _module = importlib.import_module(f"cli.{_name}")
    except ModuleNotFoundError as exc:  # a command group not built yet
        if exc.name != f"cli.{_name}":
            raise
        continue
    _module.register(app)


if __name__ == "__main__":  # pragma: no cover
    app()
