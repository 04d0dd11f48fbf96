"""``cotrainctl results``: a study as one flat table (CSV, Parquet or JSON) for pandas & co.

One row per policy × checkpoint × evaluation with every parameter of its cell and the metrics
(see :func:`cotrainctl.analysis.results.results_rows`)::

    cotrainctl results my-sweep -o my-sweep.csv      # then pd.read_csv("my-sweep.csv")
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Annotated, Any

import typer

from cotrainctl.cli.common import err
from cotrainctl.cli.run import StoreOpt
from cotrainctl.errors import UsageError
from cotrainctl.fsutil import atomic_path

FORMATS = ("csv", "parquet", "json")
PARQUET_HINT = "pip install pyarrow (or pip install 'cotrainctl[parquet]')"


def check_format(fmt: str) -> str:
    """The format asked for, lower-cased; a usage error naming the allowed ones otherwise."""
    chosen = fmt.strip().lower()
    if chosen not in FORMATS:
        raise UsageError(f"<command line>: --format must be one of {', '.join(FORMATS)}, "
                         f"got '{fmt}'")
    return chosen


def _check_output(output: Path | None, fmt: str) -> None:
    if output is None:
        if fmt == "parquet":
            raise UsageError("<command line>: --format parquet writes a binary file; give "
                             "-o FILE")
        return
    if output.is_dir():
        raise UsageError(f"<command line>: -o {output} is a folder; give a file name")
    if not output.parent.exists():
        raise UsageError(f"<command line>: -o {output}: folder {output.parent} does not exist")


def _pyarrow() -> Any:
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise UsageError(f"--format parquet needs pyarrow, which is not installed: "
                         f"{PARQUET_HINT}; or use --format csv") from None
    return pyarrow


def csv_text(rows: list[dict[str, Any]], columns: list[str]) -> str:
    """The rows as CSV with a header; absent values are empty fields."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: ("" if v is None else v) for k, v in row.items()} for row in rows)
    return buffer.getvalue()


def json_text(rows: list[dict[str, Any]]) -> str:
    """The rows as a JSON list of objects (absent values null)."""
    return json.dumps(rows, indent=1, allow_nan=False) + "\n"


def uniform_columns(rows: list[dict[str, Any]], columns: list[str]) -> list[dict[str, Any]]:
    """Rows whose columns each hold one type (a column mixing text and numbers, like an axis
    with ``natural`` and 0.5, becomes text) so that a columnar format can store them."""
    mixed = []
    for column in columns:
        kinds = {type(row[column]) for row in rows if row[column] is not None}
        if len(kinds) > 1 and not kinds <= {int, float}:
            mixed.append(column)
    if not mixed:
        return rows
    return [{k: (str(v) if k in mixed and v is not None else v) for k, v in row.items()}
            for row in rows]


def _write_atomically(output: Path, write: Any) -> None:
    """Write through a temporary file in the same folder and rename it over ``output``."""
    with atomic_path(output) as temp:
        write(temp)


def export_rows(rows: list[dict[str, Any]], columns: list[str], fmt: str,
                output: Path | None) -> None:
    """Write the rows to ``output`` (stdout when None) in ``fmt``."""
    if fmt == "parquet":
        pyarrow = _pyarrow()
        table = pyarrow.Table.from_pylist(uniform_columns(rows, columns)) if rows else \
            pyarrow.table({c: pyarrow.array([], pyarrow.null()) for c in columns})
        assert output is not None
        _write_atomically(output, lambda path: pyarrow.parquet.write_table(table, path))
        return
    text = csv_text(rows, columns) if fmt == "csv" else json_text(rows)
    if output is None:
        typer.echo(text, nl=False)
        return
    _write_atomically(output, lambda path: path.write_text(text, encoding="utf-8"))


def results(sweep: Annotated[str, typer.Argument(help="Sweep name.")],
            fmt: Annotated[str, typer.Option(
                "--format", help=f"One of {', '.join(FORMATS)}.")] = "csv",
            output: Annotated[Path | None, typer.Option(
                "-o", "--output", help="File to write (default: stdout; needed for parquet).")]
            = None,
            store: StoreOpt = None) -> None:
    """A study as one table: a row per policy × checkpoint × evaluation with every parameter
    of its cell (α, |D_T|, |D_S|, strategy, seed, preset, steps, …) and its metrics
    (successes, trials, rate, SE, action MSE, test loss).

    pandas is optional (cotrainctl's pandas extra, or pip install 'pandas>=2,<3'); with it,
    pd.read_csv(FILE) loads the CSV, and cotrainctl.api.results(SWEEP, store=STORE) returns
    the same table as a DataFrame without a file."""
    from cotrainctl.analysis.results import results_columns, results_rows
    from cotrainctl.store.db import Store
    from cotrainctl.store.results import load_sweep_results

    chosen = check_format(fmt)
    _check_output(output, chosen)
    if chosen == "parquet":
        _pyarrow()
    db = Store.open(store, create=False)
    with db.session(readonly=True) as session:
        loaded = load_sweep_results(session, sweep)
    rows = results_rows(loaded)
    columns = results_columns(rows)
    export_rows(rows, columns, chosen, output)
    for note in loaded.missing:
        err.print(f"[yellow]missing[/]: {note}")
    if output is not None:
        err.print(f"{len(rows)} rows × {len(columns)} columns of sweep {sweep} written to "
                  f"{output}", markup=False, highlight=False)


def register(app: typer.Typer) -> None:
    app.command()(results)
