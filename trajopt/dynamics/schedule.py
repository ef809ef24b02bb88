"""Contact timing: where a foot force may act besides the schedule (priced candidates around each interval) and the
schedule after the QP used some of them."""
from __future__ import annotations

import numpy as np

from motionfix.contacts import ContactSchedule

__all__: list[str] = []


def _timing_candidates(schedule: ContactSchedule, heights: np.ndarray, shift: int, max_height: float):
    """(allowed, optional) (T, P) bool: the schedule plus up to ``shift`` frames around each interval where the point
    is within ``max_height`` of the ground; optional (priced) are those and the end frames of each interval."""
    mask = np.asarray(schedule.mask, bool)
    grown = mask.copy()
    for k in range(shift):
        step = k + 1
        grown[step:] |= mask[:-step] if len(mask) > step else False
        grown[:-step] |= mask[step:] if len(mask) > step else False
    optional = grown & ~mask & (heights <= max_height)
    if shift > 0:
        # the first and last frame of every interval of 3+ frames may lose its contact, too
        inner = mask.copy()
        inner[1:] &= mask[:-1]
        inner[:-1] &= mask[1:]
        edge = mask & ~inner
        runs = mask.copy()
        runs[2:] &= mask[:-2]
        runs[:-2] &= mask[2:]
        long_enough = np.zeros_like(mask)
        long_enough[1:-1] = runs[:-2] | runs[2:] | runs[1:-1] if len(mask) > 2 else False
        optional |= edge & long_enough
    return mask | optional, optional


def _shift_note(mask: np.ndarray, used: np.ndarray, optional: np.ndarray) -> str:
    """The note counting the point-frames the QP added to the schedule ``mask`` and the optional ones it dropped."""
    added = int((used & ~mask).sum())
    removed = int((mask & optional & ~used).sum())
    return f"contact timing shifts: {added} point-frames added, {removed} removed"


def _timed_schedule(contacts: ContactSchedule, used: np.ndarray, optional: np.ndarray) -> ContactSchedule:
    """``contacts`` after timing shifts: its fixed frames plus the ``used`` ones of the ``optional`` candidates."""
    shifted = used ^ (contacts.mask & optional)
    return ContactSchedule(contacts.points, (contacts.mask & ~optional) | used,
                           np.where(optional, 0.5, contacts.confidence),
                           contacts.source + "+timing" if shifted.any() else contacts.source,
                           contacts.notes + (_shift_note(contacts.mask, used, optional),)
                           if shifted.any() else contacts.notes)
