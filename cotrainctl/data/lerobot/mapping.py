"""From the user's words to the fields the project needs: ``--map`` options, mapping files,
``--image-size``, and the mapping of a dataset's features onto ``state``, ``action``, … .
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cotrainctl.data.episodes import IMAGE_KEYS, LOWDIM_KEYS
from cotrainctl.data.lerobot.format import (
    DEFAULT_FEATURES,
    INFO_FILE,
    PROJECT_FIELDS,
    REQUIRED_FIELDS,
    LeRobotInfo,
)
from cotrainctl.errors import DatasetError

_SOURCE_RE = re.compile(r"^(?P<name>[^\[\]]+?)(?:\[(?P<start>\d*)(?::(?P<stop>\d*))?\])?$")


# -- key mapping ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class FieldSource:
    """Where a project field comes from: a feature, optionally a slice of its last axis."""

    feature: str
    start: int | None = None
    stop: int | None = None

    @classmethod
    def parse(cls, text: str, where: str, field_name: str) -> FieldSource:
        match = _SOURCE_RE.match(text.strip())
        if match is None:
            raise DatasetError(f"{where}: {field_name}: '{text}' is not a feature name; use "
                               "NAME, NAME[i] or NAME[start:stop] (e.g. observation.state[0:3])")
        start, stop = match.group("start"), match.group("stop")
        if start is None:
            return cls(match.group("name"))
        if stop is None and ":" not in text:  # NAME[i]
            return cls(match.group("name"), int(start), int(start) + 1)
        return cls(match.group("name"), int(start) if start else None,
                   int(stop) if stop else None)

    def text(self) -> str:
        if self.start is None and self.stop is None:
            return self.feature
        return f"{self.feature}[{'' if self.start is None else self.start}:" \
               f"{'' if self.stop is None else self.stop}]"

    def width(self, shape: tuple[int, ...]) -> int:
        full = shape[-1] if shape else 1
        return len(range(full)[slice(self.start, self.stop)])

    def take(self, values: np.ndarray) -> np.ndarray:
        if self.start is None and self.stop is None:
            return values
        return values[..., self.start:self.stop]


def parse_mapping_options(items: list[str]) -> tuple[dict[str, str], dict[str, str]]:
    """``FIELD=FEATURE`` command-line items → (field → feature text, field → where)."""
    mapping: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise DatasetError(f"<command line>: --map '{item}': expected FIELD=FEATURE, e.g. "
                               "--map state=observation.state[0:3]")
        mapping[name.strip()] = value.strip()
    return mapping, {name: "<command line>: --map" for name in mapping}


def load_mapping_file(path: Path | str) -> tuple[dict[str, str], dict[str, str]]:
    """A YAML mapping file ``field: feature`` → (field → feature text, field → ``file:line``)."""
    import yaml

    file = Path(path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise DatasetError(f"{file}: cannot read the mapping file ({exc.strerror})") from None
    try:
        text = data.decode("utf-8")
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except UnicodeDecodeError:
        raise DatasetError(f"{file}: not UTF-8 text; a mapping file is YAML "
                           "(field: feature name)") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else 1
        raise DatasetError(f"{file}:{line}: invalid YAML: "
                           f"{getattr(exc, 'problem', None) or exc}") from None
    if not isinstance(node, yaml.MappingNode):
        raise DatasetError(f"{file}:1: a mapping file maps project fields to feature names, "
                           f"e.g. 'state: observation.state[0:3]'")
    mapping: dict[str, str] = {}
    where: dict[str, str] = {}
    for key, value in node.value:
        line = f"{file}:{key.start_mark.line + 1}"
        if not isinstance(value, yaml.ScalarNode) or not isinstance(key, yaml.ScalarNode):
            raise DatasetError(f"{line}: '{getattr(key, 'value', key)}' must map to one feature "
                               "name (a string)")
        mapping[str(key.value)] = str(value.value)
        where[str(key.value)] = line
    return mapping, where


def resolve_mapping(info: LeRobotInfo, given: Mapping[str, str],
                    where: Mapping[str, str] | None = None) -> dict[str, FieldSource]:
    """The full field → source mapping: the ones given plus the defaults the dataset has.

    Raises:
        DatasetError: an unknown project field, a feature the dataset lacks (the message lists
            the features it has), a low-dim slice of the wrong width, a non-camera feature
            mapped to a camera, a missing required field or half of the camera pair.
    """
    where = dict(where or {})
    unknown = [name for name in given if name not in PROJECT_FIELDS]
    if unknown:
        name = unknown[0]
        raise DatasetError(f"{where.get(name, '<command line>')}: unknown field '{name}'; "
                           f"the fields are {', '.join(PROJECT_FIELDS)}")
    chosen: dict[str, FieldSource] = {}
    for name in PROJECT_FIELDS:
        if name in given:
            chosen[name] = FieldSource.parse(given[name], where.get(name, "<command line>"), name)
        elif DEFAULT_FEATURES[name] in info.features:
            chosen[name] = FieldSource(DEFAULT_FEATURES[name])
    for name, source in chosen.items():
        at = where.get(name, f"{info.path / INFO_FILE} (default mapping)")
        if source.feature not in info.features:
            raise DatasetError(f"{at}: {name}: the dataset has no feature '{source.feature}'; "
                               f"it has: {info.available()}")
        if name in IMAGE_KEYS:
            if not info.is_camera(source.feature) or source.start is not None:
                raise DatasetError(f"{at}: {name}: '{source.text()}' is not a camera stream "
                                   "(dtype video or image); cameras map to a whole feature")
            continue
        if info.is_camera(source.feature):
            raise DatasetError(f"{at}: {name}: '{source.feature}' is a camera stream; {name} "
                               f"needs {LOWDIM_KEYS[name]} numbers")
        width = source.width(info.shape(source.feature))
        if width != LOWDIM_KEYS[name]:
            raise DatasetError(
                f"{at}: {name} needs {LOWDIM_KEYS[name]} values, '{source.text()}' gives {width} "
                f"(shape {list(info.shape(source.feature))}); pick them with a slice, e.g. "
                f"{name}={source.feature}[0:{LOWDIM_KEYS[name]}]")
    missing = [name for name in REQUIRED_FIELDS if name not in chosen]
    if missing:
        raise DatasetError(
            f"{info.path}: no source for {', '.join(missing)} (required: "
            f"{', '.join(REQUIRED_FIELDS)}); map them with --map FIELD=FEATURE or a --mapping "
            f"file; the dataset's features are: {info.available()}")
    cameras = [name for name in IMAGE_KEYS if name in chosen]
    if len(cameras) == 1:
        other = next(name for name in IMAGE_KEYS if name not in chosen)
        raise DatasetError(f"{info.path}: {cameras[0]} is mapped but {other} is not (the "
                           "cameras come as a pair, or none for a state-only dataset); map "
                           f"--map {other}=FEATURE; camera features: "
                           + ", ".join(n for n in info.features if info.is_camera(n)))
    return chosen


def mapping_text(mapping: Mapping[str, FieldSource]) -> dict[str, str]:
    """A resolved mapping as plain text (task params)."""
    return {name: source.text() for name, source in mapping.items()}


def parse_image_size(text: str, where: str = "<command line>: --image-size") -> tuple[int, int]:
    """``H,W`` (or one number for a square) → (H, W)."""
    parts = [p.strip() for p in text.replace("x", ",").split(",") if p.strip()]
    try:
        size = tuple(int(p) for p in parts)
    except ValueError:
        size = ()
    if len(size) == 1:
        size = (size[0], size[0])
    if len(size) != 2 or min(size) < 8 or max(size) > 4096:
        raise DatasetError(f"{where}: '{text}' is not an image size; give H,W (e.g. 96,96), "
                           "each between 8 and 4096 pixels")
    return size[0], size[1]  # type: ignore[return-value]
