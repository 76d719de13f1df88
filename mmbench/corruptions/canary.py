"""The canary: did each scheduled corruption reach the policy?

``CorruptionWrapper``'s ``info["clean"]`` carries the step's observation before corruption, so
whoever receives the observation (``run_episodes``) can count the steps whose observation
actually differed from the clean one (``differed_keys``) beside those scheduled, and
``canary_flag`` tells a family that silently did nothing from one whose semantics allow an
unchanged observation now and then.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: the fraction of scheduled steps whose observation must differ from the clean one, below
#: which a cell is flagged: a family may legitimately leave an observation as it was (failure
#: on an already-zero frame, salt-and-pepper hitting no element of a short vector or only
#: elements already at their extreme, patches on a black region, puzzle tiles that look
#: alike, a texture on a frame with no background), so the floor is what its semantics allow
#: with a wide margin; a family not named here (a plugin's) gets ``CANARY_FLOOR_DEFAULT``
CANARY_FLOOR: dict[str, float] = {"gaussian": 0.5, "salt_pepper": 0.25, "patches": 0.25,
                                  "puzzle": 0.25, "texture": 0.25, "failure": 0.1,
                                  "hallucination": 0.5}
CANARY_FLOOR_DEFAULT = 0.5


def differed_keys(obs: dict[str, np.ndarray], info: dict[str, Any]) -> list[str]:
    """The modalities of ``obs`` that differ from ``info["clean"]`` (none without it). An
    uncorrupted modality is the clean array itself, so only corrupted ones are compared."""
    clean = info.get("clean")
    if clean is None or clean is obs:
        return []
    return [k for k, v in obs.items()
            if v is not clean.get(k) and not np.array_equal(v, clean.get(k))]


def canary_flag(family: str, scheduled: dict[str, int], differed: dict[str, int]) -> bool:
    """Did corruption scheduled on a modality fail to reach the observation (far fewer
    differing steps than ``CANARY_FLOOR`` allows, none at all), or did a modality differ on
    more steps than were scheduled (corruption leaking onto clean steps)?"""
    floor = CANARY_FLOOR.get(family, CANARY_FLOOR_DEFAULT)
    for key in set(scheduled) | set(differed):
        n, d = int(scheduled.get(key, 0)), int(differed.get(key, 0))
        if d > n or (n > 0 and (d == 0 or d < floor * n)):
            return True
    return False
