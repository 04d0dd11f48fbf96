"""``cotrainctl.api.results``: the ``cotrainctl results`` table as a pandas DataFrame."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import pytest

from cotrainctl import api
from cotrainctl.errors import NoStoreError, UsageError
from cotrainctl.store.db import Store
from tests.cli.test_cli_core import cli
from tests.report.fabricate import fabricate

pd = pytest.importorskip("pandas", reason="pandas (the pandas extra) is not installed")


def same(frame_value: object, csv_text: str) -> bool:
    """A DataFrame cell equals the CSV field the command wrote for the same row and column."""
    if frame_value is None or (isinstance(frame_value, float) and math.isnan(frame_value)):
        return csv_text == ""
    if isinstance(frame_value, bool):
        return csv_text == str(frame_value)
    if isinstance(frame_value, int | float):
        return csv_text != "" and math.isclose(float(frame_value), float(csv_text),
                                               rel_tol=1e-12, abs_tol=0.0)
    return str(frame_value) == csv_text


def test_frame_equals_the_csv_of_the_command(store: Store, store_dir: Path, monkeypatch,  # type: ignore[no-untyped-def]
                                             capsys) -> None:
    fabricate(store, videos=False)
    code, out, err = cli(monkeypatch, capsys, "results", "fab", "--store", str(store_dir))
    assert code == 0, err
    reader = csv.DictReader(io.StringIO(out))
    rows = list(reader)
    for given in (store_dir, str(store_dir), store):  # a folder, its path as text, an open store
        frame = api.results("fab", store=given)
        assert isinstance(frame, pd.DataFrame)
        assert list(frame.columns) == reader.fieldnames
        assert len(frame) == len(rows) == 12  # 6 policies × checkpoints 100 and 200
        for (_, line), row in zip(frame.iterrows(), rows, strict=True):
            for column in frame.columns:
                assert same(line[column], row[column]), (column, line[column], row[column])
    # the same function at the package's top level, imported on first use
    import cotrainctl

    assert cotrainctl.results is api.results
    # numbers are numbers: a notebook can compute with the columns at once
    assert frame["n_trials"].dtype.kind == "i" and frame["success_rate"].dtype.kind == "f"
    assert frame["is_best"].dtype == bool
    best = frame[frame["is_best"]]
    assert sorted(best["n_success"]) == [1, 1, 2, 2, 3, 3]
    assert (best["success_rate"] == best["n_success"] / best["n_trials"]).all()


def test_errors_name_the_problem(store: Store, store_dir: Path, tmp_path: Path,
                                 monkeypatch: pytest.MonkeyPatch) -> None:
    fabricate(store, videos=False)
    with pytest.raises(UsageError, match="no sweep named 'nope' in the store; sweeps: fab"):
        api.results("nope", store=store_dir)
    with pytest.raises(NoStoreError):
        api.results("fab", store=tmp_path / "elsewhere")
    assert not (tmp_path / "elsewhere").exists()  # nothing was made

    import builtins

    real_import = builtins.__import__

    def no_pandas(name: str, *args, **kwargs):  # type: ignore[no-untyped-def]
        if name == "pandas" or name.startswith("pandas."):
            raise ImportError(f"No module named '{name}'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pandas)
    with pytest.raises(ImportError, match=r"pip install 'cotrainctl\[pandas\]'"):
        api.results("fab", store=store_dir)
