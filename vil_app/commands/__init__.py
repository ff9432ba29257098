"""CLI command modules. Each module defines ``register(app: typer.Typer)`` and keeps heavy imports
inside the command functions so that ``vil-app --help`` stays fast."""
