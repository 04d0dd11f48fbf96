"""Task specs and their content-addressed identity.

A task's id is the SHA-256 of the canonical JSON of (kind, kind version, params, inputs), where
inputs are (role, input task id) pairs. Same id = same work, whichever cell, sweep or recipe
asks for it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any


def canonical_json(value: Any) -> str:
    """Deterministic JSON: sorted keys, no spaces; ``1.0`` stays distinct from ``1``."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def task_id(kind: str, version: int, params: dict[str, Any], inputs: dict[str, str]) -> str:
    return _hash(kind, version, canonical_json(params), inputs)


def _hash(kind: str, version: int, params_json: str, inputs: dict[str, str]) -> str:
    # exactly canonical_json({"inputs", "kind", "params", "version"}), built from the parts
    payload = (f'{{"inputs":{canonical_json(sorted(inputs.items()))},'
               f'"kind":{json.dumps(kind)},"params":{params_json},"version":{int(version)}}}')
    return hashlib.sha256(payload.encode()).hexdigest()


@dataclass(frozen=True)
class TaskSpec:
    """One unit of work in the plan."""

    kind: str
    version: int
    params: dict[str, Any]
    inputs: dict[str, str]  # role → input task id
    label: str
    id: str = field(default="")
    #: canonical JSON of ``params`` (what the id hashes; stored as is)
    params_json: str = field(default="", repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.params_json:
            object.__setattr__(self, "params_json", canonical_json(self.params))
        if not self.id:
            object.__setattr__(self, "id", _hash(self.kind, self.version, self.params_json,
                                                 self.inputs))

    @property
    def short_id(self) -> str:
        return self.id[:12]
