"""The settings of a study, one typed model per concern, each declared once.

================  ==========================================================================
concern           model (module)
================  ==========================================================================
data              :class:`~cotrainctl.settings.data.DataSettings` (a generator's part:
                  :class:`~cotrainctl.settings.data.GeneratorSettings`)
policy            :class:`~cotrainctl.settings.policy.PolicySettings` (what sizes a task:
                  :class:`~cotrainctl.settings.policy.PolicyShape`)
training          :class:`~cotrainctl.settings.train.TrainSettings`
evaluation        :class:`~cotrainctl.settings.evaluation.EvalSettings`
sweeps that       :class:`~cotrainctl.settings.sweep.PromotionSettings`,
spend less        :class:`~cotrainctl.settings.sweep.StoppingSettings`,
                  :class:`~cotrainctl.settings.sweep.SearchSettings`
a cell's place    :class:`~cotrainctl.settings.coords.CellCoords`
================  ==========================================================================

The recipe's sections *are* these models (``recipe/models.py`` subclasses them only to add what
belongs to the sweep: α, the normalizer, λ), a task's params are these models plus what the
planner resolves (``tasks/train.py``, ``tasks/eval.py``, ``tasks/datagen.py``), and the
trainer's config is :class:`TrainSettings` plus the trainer's own constants
(``train/config.py``). A new knob is a field here (and, so that old plans keep their task ids,
its name in its model's ``named_when_set``), and that is all that has to be declared: the
recipe accepts it (``train.<name>``), the task params carry it, the trainer reads it. A test
(``tests/settings/test_settings.py``) fails when a model re-declares a field of its concern.

The modules import pydantic and the registries only: no torch, no Drake.
"""

from cotrainctl.settings.coords import CellCoords
from cotrainctl.settings.data import DataSettings, GeneratorSettings
from cotrainctl.settings.evaluation import EvalSettings
from cotrainctl.settings.policy import PolicySettings, PolicyShape
from cotrainctl.settings.train import TrainSettings

__all__ = ["CellCoords", "DataSettings", "EvalSettings", "GeneratorSettings", "PolicySettings",
           "PolicyShape", "TrainSettings"]
