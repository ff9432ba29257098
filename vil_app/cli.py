"""The ``vil-app`` command line: thin. Each command module in ``vil_app.commands`` registers its
commands on the app; the work is done by pipeline/stage functions."""

from __future__ import annotations

import importlib
import pkgutil
import sys

import typer

from vil_app import __version__
from vil_app.errors import VilError

app = typer.Typer(
    name="vil-app",
    help="Learn task-oriented grasping and rearrangement skills from human RGB-D videos and "
    "execute them on a simulated ARMAR-DE humanoid.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"vil-app {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """vil-app command line."""


def _register_commands() -> None:
    import vil_app.commands as commands

    for mod in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if mod.name.startswith("_"):
            continue
        module = importlib.import_module(f"vil_app.commands.{mod.name}")
        module.register(app)


_register_commands()


def main() -> None:
    """Console-script entry point: user errors print one clear line and exit 2."""
    try:
        app()
    except VilError as e:
        typer.secho(f"error: {e}", fg=typer.colors.RED, err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
