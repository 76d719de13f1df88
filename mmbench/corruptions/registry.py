"""The corruption registry. A new family is one function plus one registration line here
(and its parameters in each suite's table in ``params.py``)."""

from __future__ import annotations

from mmbench.corruptions import families as F
from mmbench.corruptions.families import Family, FamilyFn
from mmbench.registry import Registry

CORRUPTIONS: Registry[Family] = Registry("corruption")

ANY = "any"  # the results' ``modality`` value of the default, uniformly drawn modalities


def _reg(name: str, kinds: frozenset[str], fn: FamilyFn, description: str,
         needs_background: bool = False, needs_bank: bool = False) -> None:
    CORRUPTIONS.register(name, Family(name, kinds, fn, needs_background, needs_bank),
                         description,
                         kinds=sorted(kinds))


_reg("gaussian", F.ALL_KINDS, F.gaussian,
     "additive N(0, sigma^2) noise, clipped to the valid range")
_reg("salt_pepper", F.ALL_KINDS, F.salt_pepper,
     "each element set to its min or max with probability ratio (50/50)")
_reg("patches", F.IMAGE_KINDS, F.patches, "a random rectangle of the image (area fraction) zeroed")
_reg("puzzle", F.IMAGE_KINDS, F.puzzle, "the image cut into a 3x3 grid and the tiles shuffled")
_reg("texture", F.RGB_ONLY, F.texture, "the background replaced by a procedural texture",
     needs_background=True)
_reg("failure", F.ALL_KINDS, F.failure, "the modality is set to zeros")
_reg("hallucination", F.ALL_KINDS, F.hallucination,
     "replaced by a clean observation of the same modality from another episode",
     needs_bank=True)


def families_for(kinds: dict[str, str], mods: int = 1,
                 modality: str | None = None) -> dict[str, list[str]]:
    """The one answer to "which families apply to which modalities of this task":
    family name -> the modality keys of ``kinds`` (``{key: kind}``) it can corrupt, for the
    families that can corrupt ``mods`` of them at once (and ``modality``, when named)."""
    out = {}
    for e in CORRUPTIONS:
        cands = e.obj.candidates(kinds)
        if modality is not None:
            cands = [k for k in cands if k == modality]
        if len(cands) >= mods:
            out[e.name] = cands
    return out


def target_candidates(kinds: dict[str, str], family_name: str, modality: str | None,
                      mods: int) -> list[str]:
    """The modalities an event may hit: every one the family applies to, or only
    ``modality``. Refuses, with one line naming the valid choices, a modality the task
    lacks, one the family does not apply to, or ``mods`` other than 1 with a target."""
    cands = CORRUPTIONS.get(family_name).candidates(kinds)
    if modality is None or modality == ANY:
        return cands
    if modality not in kinds:
        raise ValueError(f"--modality '{modality}': the task has no such modality; valid "
                         f"choices: {', '.join([ANY, *kinds])}")
    if modality not in cands:
        raise ValueError(f"--modality '{modality}': '{family_name}' does not apply to "
                         f"{kinds[modality]} modalities; valid choices for it: "
                         f"{', '.join([ANY, *cands])}")
    if mods != 1:
        raise ValueError(f"--modality '{modality}' corrupts that one modality: --mods must "
                         f"be 1, got {mods}")
    return [modality]
