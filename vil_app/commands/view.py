"""``vil-app view FILE.rrd``: open a recording in the Rerun viewer (native, or web on localhost)."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("view")
    def view(
        file: Path = typer.Argument(
            ..., help="A Rerun recording (.rrd) written by a vil-app command."
        ),
        web: bool = typer.Option(
            False, "--web", help="Serve the web viewer on localhost instead (no display needed)."
        ),
        host: str = typer.Option("127.0.0.1", help="Address the web viewer binds to."),
        web_port: int = typer.Option(9090, help="HTTP port of the web viewer (0 = any free port)."),
        grpc_port: int = typer.Option(
            9876, help="gRPC port that streams the recording (0 = any free port)."
        ),
    ) -> None:
        """Open a recording in the Rerun viewer (--web: serve it on localhost and print the URL)."""
        import signal
        import sys

        from vil_app.viz.viewer import free_port, open_native, serve_web

        if not web:
            raise typer.Exit(open_native(file))
        # SIGTERM must also stop the viewer process (its default would leave it orphaned).
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
        viewer = serve_web(
            file,
            host=host,
            web_port=web_port or free_port(host),
            grpc_port=grpc_port or free_port(host),
        )
        typer.echo(
            f"Rerun web viewer for {file}:\n  {viewer.url}\nOpen it in a browser; Ctrl-C stops the viewer."
        )
        try:
            viewer.process.wait()
        except KeyboardInterrupt:
            pass
        finally:
            viewer.stop()
