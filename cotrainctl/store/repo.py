"""The old home of the plan recorder and the finders; the names live elsewhere now.

Reads are in :mod:`cotrainctl.store.queries`, writes in :mod:`cotrainctl.store.writes`. This
module only re-exports them for existing callers; new code imports from those two.
"""

from __future__ import annotations

from cotrainctl.store.queries import (  # noqa: F401
    CHUNK,
    chunks,
    dependencies,
    existing_task_ids,
    find_sweep,
    find_task,
    sweep_task_ids,
)
from cotrainctl.store.writes import bulk_insert, record_plan  # noqa: F401
