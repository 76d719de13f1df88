"""The protocol's fixed facts, each written once: the paper's corruption levels, the frame
stack, and the seed tags that keep validation, evaluation and corruption streams apart."""

from __future__ import annotations

#: per-step corruption probabilities of the paper's tables and figures
PAPER_LEVELS: tuple[float, ...] = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99)
#: the columns of the paper's severity tables: its corrupted levels (clean is its own row)
PAPER_TABLE_LEVELS: tuple[float, ...] = tuple(x for x in PAPER_LEVELS if x > 0)

#: frames stacked per modality (the paper's appendix: 3 for every task)
FRAME_STACK = 3

#: added to the run seed for training's clean validation episodes, so they never share a
#: start-state seed with ``mmbench evaluate`` (whose episode seeds are keyed by EVAL_TAG)
VALIDATION_SEED_OFFSET = 1_000_003

#: first word of every evaluation episode's seed sequence
EVAL_TAG = 0xE7A1

#: first word of the seed of training-time corruption (``train.corruption``): never the
#: same stream as an evaluation's
TRAIN_TAG = 0x7A1C

#: checkpoints a run folder keeps: the best clean validation return, and the last weights
CHECKPOINTS = ("best", "final")


def checkpoint_file(name: str) -> str:
    """The file of checkpoint ``name`` (one of ``CHECKPOINTS``) in a run folder."""
    return f"checkpoint_{name}.pt"
