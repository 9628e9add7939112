"""The ``laqa`` command line (typer + rich). One module per command group."""
