"""``cotrainctl store``: schema migrations and where things live."""

from __future__ import annotations

import typer

from cotrainctl.cli.common import out
from cotrainctl.cli.run import StoreOpt

store_app = typer.Typer(help="Store maintenance: migrations, locations.", no_args_is_help=True)


@store_app.command()
def upgrade(store: StoreOpt = None) -> None:
    """Apply pending schema migrations (Alembic) to the store."""
    from cotrainctl.store.db import Store

    db = Store.open(store, check=False)
    before = db.current_revision()
    db.upgrade()
    out.print(f"{db.url}: schema {before or '(empty)'} → {db.current_revision()}")


@store_app.command()
def info(store: StoreOpt = None) -> None:
    """Where the store keeps its database, artifacts, work folders, logs and reports."""
    from cotrainctl.store.db import Store

    db = Store.open(store)
    layout = db.layout
    out.print(f"database   {db.url} (schema {db.current_revision()})")
    for name in ("artifacts", "work", "logs", "reports"):
        out.print(f"{name:<10} {getattr(layout, name)}")


def register(app: typer.Typer) -> None:
    app.add_typer(store_app, name="store")
