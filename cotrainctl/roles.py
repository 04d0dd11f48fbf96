"""The roles a sweep's cells give their tasks, where planner, recipe, store and dashboard meet.

A neutral module (no imports). A cell names its tasks by role (``cell_tasks`` rows): its
datasets (:data:`DATASET_ROLES`), one role per task the planner plans in every cell, named
after the task's kind (``train``, ``eval``, ``finetune``, ``probe``, …), and the recipe's extra
tasks under their ``as``. A policy's evaluation has the role :func:`evaluation_role` gives, so
results and the dashboard pair each policy with its evaluation by name, whatever the policy's
kind.
"""

#: the datasets of a cell: target demos, sim demos, the held-out test set
DATASET_ROLES: tuple[str, ...] = ("target", "sim", "test")
#: the cell's own policy, the one every cell trains (its evaluation is ``eval``)
TRAIN_ROLE = "train"
#: the cell's finetuned policy (recipe section ``finetune``; its variant is a cell coordinate)
FINETUNE_ROLE = "finetune"


def evaluation_role(policy_role: str) -> str:
    """The role of the evaluation of the policy with role ``policy_role``: ``eval`` for the
    cell's ``train`` policy, ``eval_<role>`` for any other (``eval_finetune``, or
    ``eval_distill`` for an extra task ``as: distill``)."""
    return "eval" if policy_role == TRAIN_ROLE else f"eval_{policy_role}"
