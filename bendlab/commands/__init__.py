"""CLI command modules, one per topic; each exposes ``register(app: typer.Typer)``."""
