"""The scheduler: turns finished evaluations into new ones through the one BO loop.

It owns no optimisation logic (that is :func:`service.loop.plan`): it loads a study's rows,
calls the loop and persists its plan. Each part has a module of its own:

- :mod:`.planning`: read a study and its evaluations, ask the loop for a :class:`Step`;
- :mod:`.persistence`: write a step (the one write path: a version-guarded UPDATE of the
  study, then its new evaluations and surrogate snapshot);
- :mod:`.lifecycle`: create, start, pause, resume and cancel studies;
- :mod:`.repair`: repair what a lost message or a lost worker left behind;
- :mod:`.transfer`: import a study from its exported document.

Every function takes the caller's session and only flushes; the caller commits and, *after*
the commit, sends the returned evaluation ids to their queues (``service.dispatch``). The
database is the source of truth, so a lost message only delays a study until
:func:`reconcile` re-sends it.
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from .errors import DocumentError, StepOutdated, StudyNotFound, StudyStateError
from .lifecycle import (
    cancel_study,
    create_study,
    pause_study,
    resume_study,
    start_study,
)
from .persistence import apply_step
from .planning import Step, plan_step
from .repair import reconcile, stalled_studies
from .transfer import import_study

__all__ = [
    "DocumentError",
    "Step",
    "StepOutdated",
    "StudyNotFound",
    "StudyStateError",
    "advance",
    "apply_step",
    "cancel_study",
    "create_study",
    "import_study",
    "pause_study",
    "plan_step",
    "reconcile",
    "resume_study",
    "stalled_studies",
    "start_study",
]


def advance(session: Session, study_id: int) -> list[int]:
    """Plan and apply one scheduling step in the caller's transaction.

    Returns:
        The new evaluation ids (possibly none), to send after the commit.

    Raises:
        StudyNotFound: no study has this id.
        StepOutdated: the study changed while the step was planned (plan again).
    """
    return apply_step(session, plan_step(session, study_id))
