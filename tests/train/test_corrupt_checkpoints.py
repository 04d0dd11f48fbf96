"""Corrupt checkpoints and datasets are refused with a message naming the file, never a traceback.

A real (tiny ACT, state observations) checkpoint is trained once; each test corrupts a copy of
it and runs the real ``cotrainctl export`` on it.
"""

from __future__ import annotations

import json
import math
import shutil
import struct
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from cotrainctl.data.episodes import EpisodeDataset
from cotrainctl.errors import DatasetError
from cotrainctl.testing.datasets import write_synthetic_dataset
from cotrainctl.train import checkpoint as checkpoint_module
from cotrainctl.train.checkpoint import CONFIG_FILE, POLICY_WEIGHTS, CheckpointError
from cotrainctl.train.trainer import Trainer
from tests.cli.test_cli_core import cli
from tests.policy.test_act import micro, train_data, trainer_config


@pytest.fixture(scope="module")
def trained(tmp_path_factory, stores) -> Path:
    """A real checkpoint folder, written by the Trainer (tiny ACT on state observations)."""
    config = micro()
    root = tmp_path_factory.mktemp("corrupt-source")
    Trainer(config, trainer_config(steps=2), train_data(stores, config), root).run()
    return root / "checkpoints" / "2"


@pytest.fixture
def ckpt(trained: Path, tmp_path: Path) -> Path:
    """A copy of the trained checkpoint, for a test to corrupt."""
    return Path(shutil.copytree(trained, tmp_path / "ckpt"))


@pytest.fixture(autouse=True)
def _no_debug(monkeypatch) -> None:
    monkeypatch.delenv("COTRAINCTL_DEBUG", raising=False)


def export(monkeypatch, capsys, folder: Path, *flags: str) -> tuple[int, str, str]:
    bundle = folder.parent / "bundle"
    return cli(monkeypatch, capsys, "export", str(folder), "-o", str(bundle), *flags)


def refuses(monkeypatch, capsys, folder: Path, names: Path | str, *fragments: str) -> str:
    """Export ``folder``: exit 2, a message naming ``names`` and ``fragments``, no traceback,
    no bundle. Returns the error text."""
    code, out, err = export(monkeypatch, capsys, folder)
    text = " ".join((out + err).split())  # whatever the console's line breaks
    assert code == 2, text
    assert "Traceback" not in out + err
    assert str(names) in text, text
    for fragment in fragments:
        assert fragment in text, text
    assert not (folder.parent / "bundle").exists()
    assert not (folder.parent / ".bundle.tmp").exists()
    return text


def _forbid_loading(monkeypatch) -> None:
    """Fail the test should the tensors be loaded (allocated) at all."""
    def forbidden(*args, **kwargs):
        raise AssertionError("tensors were loaded from a file that should have been refused")

    monkeypatch.setattr(checkpoint_module, "load_file", forbidden)


def _rewrite(path: Path, change: Callable[[dict[str, torch.Tensor]], None]) -> None:
    weights = load_file(str(path))
    change(weights)
    save_file(weights, str(path))


def _raw_safetensors(header: dict, data: bytes) -> bytes:
    raw = json.dumps(header).encode()
    return struct.pack("<Q", len(raw)) + raw + data


# -- safetensors files ----------------------------------------------------------------------------
def test_an_empty_weights_file(monkeypatch, capsys, ckpt: Path) -> None:
    (ckpt / POLICY_WEIGHTS).write_bytes(b"")
    refuses(monkeypatch, capsys, ckpt, ckpt / POLICY_WEIGHTS, "is empty")


@pytest.mark.parametrize("keep", [0.5, 20])
def test_a_truncated_weights_file(monkeypatch, capsys, ckpt: Path, keep: float) -> None:
    path = ckpt / POLICY_WEIGHTS
    raw = path.read_bytes()
    path.write_bytes(raw[:int(len(raw) * keep) if keep < 1 else int(keep)])  # in data / header
    refuses(monkeypatch, capsys, ckpt, path, "truncated")


def test_a_huge_header_length_is_refused_before_reading_it(monkeypatch, capsys,
                                                           ckpt: Path) -> None:
    path = ckpt / POLICY_WEIGHTS
    raw = path.read_bytes()
    path.write_bytes(struct.pack("<Q", 2 ** 62) + raw[8:])
    _forbid_loading(monkeypatch)
    refuses(monkeypatch, capsys, ckpt, path, f"header length says {2 ** 62} bytes")


def test_a_huge_declared_shape_is_refused_without_allocating_it(monkeypatch, capsys,
                                                                ckpt: Path) -> None:
    path = ckpt / POLICY_WEIGHTS
    shape = [2 ** 20, 2 ** 20, 1024]  # 4 PiB of float32
    nbytes = math.prod(shape) * 4
    path.write_bytes(_raw_safetensors(
        {"w": {"dtype": "F32", "shape": shape, "data_offsets": [0, nbytes]}}, bytes(16)))
    _forbid_loading(monkeypatch)
    refuses(monkeypatch, capsys, ckpt, path, "tensor 'w'", str(shape), "truncated or corrupt")


def test_a_header_that_is_not_json(monkeypatch, capsys, ckpt: Path) -> None:
    path = ckpt / POLICY_WEIGHTS
    path.write_bytes(struct.pack("<Q", 12) + b"\xff not json!" + bytes(64))
    refuses(monkeypatch, capsys, ckpt, path, "header is not JSON")


def test_a_weight_of_the_wrong_shape_names_the_tensor_and_both_shapes(monkeypatch, capsys,
                                                                      ckpt: Path) -> None:
    path = ckpt / POLICY_WEIGHTS
    weights = load_file(str(path))
    name = next(k for k, v in weights.items() if v.ndim == 2)
    want = list(weights[name].shape)
    wrong = [want[0] + 1, *want[1:]]
    _rewrite(path, lambda w: w.__setitem__(name, torch.zeros(wrong)))
    refuses(monkeypatch, capsys, ckpt, path, f"tensor '{name}'", f"shape {wrong}",
            f"needs {want}")


# -- config.json ----------------------------------------------------------------------------------
def test_a_missing_config(monkeypatch, capsys, ckpt: Path) -> None:
    (ckpt / CONFIG_FILE).unlink()
    refuses(monkeypatch, capsys, ckpt, ckpt / CONFIG_FILE, "lacks config.json")


def test_a_config_that_is_not_json(monkeypatch, capsys, ckpt: Path) -> None:
    (ckpt / CONFIG_FILE).write_text('{"policy": {"horizon": 16,')
    refuses(monkeypatch, capsys, ckpt, ckpt / CONFIG_FILE, "not valid JSON")


def test_a_config_with_unknown_fields(monkeypatch, capsys, ckpt: Path) -> None:
    config = json.loads((ckpt / CONFIG_FILE).read_text())
    config["policy"]["warp_drive"] = True
    (ckpt / CONFIG_FILE).write_text(json.dumps(config))
    refuses(monkeypatch, capsys, ckpt, ckpt / CONFIG_FILE, "unknown", "warp_drive")


def test_the_library_raises_a_project_error_that_is_still_a_missing_file(
        ckpt: Path) -> None:
    (ckpt / POLICY_WEIGHTS).write_bytes(b"")
    with pytest.raises(CheckpointError, match="is empty"):
        checkpoint_module.read_checkpoint(ckpt)
    (ckpt / POLICY_WEIGHTS).unlink()
    with pytest.raises(FileNotFoundError, match="lacks policy.safetensors"):
        checkpoint_module.read_checkpoint(ckpt)


# -- non-finite weights ---------------------------------------------------------------------------
def test_nan_weights_are_refused_unless_allowed(monkeypatch, capsys, ckpt: Path) -> None:
    path = ckpt / POLICY_WEIGHTS
    name = sorted(k for k, v in load_file(str(path)).items() if v.is_floating_point())[-1]

    def poison(weights: dict[str, torch.Tensor]) -> None:
        weights[name] = weights[name].clone()
        weights[name].view(-1)[0] = float("nan")

    _rewrite(path, poison)
    refuses(monkeypatch, capsys, ckpt, path, f"tensor '{name}'", "NaN or infinite",
            "--allow-nonfinite")
    code, out, err = export(monkeypatch, capsys, ckpt, "--allow-nonfinite")
    assert code == 0, out + err
    assert "Traceback" not in out + err
    text = " ".join(err.split())
    assert "warning:" in text and f"tensor '{name}'" in text and str(path) in text
    assert (ckpt.parent / "bundle" / "bundle.json").is_file()


# -- datasets -------------------------------------------------------------------------------------
@pytest.mark.parametrize(("dtype", "shown"), [("variable_length_bytes", "object"),
                                              (str, "StringDType")])
def test_a_dataset_array_of_object_dtype_is_a_dataset_error(tmp_path: Path, dtype,
                                                             shown: str) -> None:
    import zarr

    path = write_synthetic_dataset(tmp_path / "d.zarr", 1, image_size=8)
    data = zarr.open_group(str(path), mode="a")["data"]
    frames = data["target"].shape[0]
    del data["target"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zarr: no v3 specification for variable-length bytes
        target = data.create_array("target", shape=(frames, 3), dtype=dtype)
        target[:] = np.full((frames, 3), b"x" if shown == "object" else "x", dtype=object)
    with pytest.raises(DatasetError) as raised:
        EpisodeDataset.open(path)
    message = str(raised.value)
    assert str(path) in message and "data/target" in message and shown in message
    assert "allowed: float, integer or bool" in message
