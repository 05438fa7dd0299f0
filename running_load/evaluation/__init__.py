"""Agreement with a recorded force (no ROS import): reference contacts, matching, metrics, scoring.

* :mod:`.reference`: contacts of a force-plate or treadmill force (20 N, ``CONTACT_THRESHOLD_N``);
* :mod:`.matching`: detections paired one to one with them (20 ms, ``MATCH_TOLERANCE_S``);
* :mod:`.metrics`: RMSE, MAPE, Bland-Altman;
* :mod:`.scoring`: the chain of the three (:func:`match_reference`), reference stances, model scores;
* :mod:`.streaming`: the same figures while a bag streams, in bounded memory.
"""

from running_load.evaluation.matching import ContactMatch, match_contacts
from running_load.evaluation.metrics import BlandAltman, StanceAgreement, bland_altman, mape, stance_agreement
from running_load.evaluation.reference import ReferenceContact, reference_contacts
from running_load.evaluation.scoring import (
    WINDOW_PAD_S,
    MatchedForce,
    ModelScore,
    ReferenceMatch,
    ReferenceStance,
    match_reference,
    merge_scores,
    reference_stances,
    score_model,
)

__all__ = [
    "WINDOW_PAD_S",
    "BlandAltman",
    "ContactMatch",
    "MatchedForce",
    "ModelScore",
    "ReferenceContact",
    "ReferenceMatch",
    "ReferenceStance",
    "StanceAgreement",
    "bland_altman",
    "mape",
    "match_contacts",
    "match_reference",
    "merge_scores",
    "reference_contacts",
    "reference_stances",
    "score_model",
    "stance_agreement",
]
