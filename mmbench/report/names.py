"""Names in one place: model order and display names, the paper's task names and table
labels, the modality-ablation settings, the corruption families' display names."""

from __future__ import annotations

#: the paper's row order: baselines, then (below a rule) MetricMM's ablations and MetricMM last
BASELINE_ORDER = ["linearcomb", "concat", "curl", "gmc", "amdf", "coral"]
OURS_ORDER = ["metricmm-noinv", "metricmm-nometric", "metricmm"]
OURS = "metricmm"
DISPLAY = {"linearcomb": "LinearComb", "concat": "ConCat", "curl": "CURL", "gmc": "GMC",
           "amdf": "AMDF", "coral": "CORAL", "metricmm": "MetricMM",
           "metricmm-noinv": "MetricMM w/o L_inv", "metricmm-nometric": "MetricMM w/o L+/L-"}
DISPLAY_TEX = {"metricmm-noinv": r"MetricMM w/o $\mathcal{L}_{inv}$",
               "metricmm-nometric": r"MetricMM w/o $\mathcal{L}_{+}/\mathcal{L}_{-}$"}
#: the published CSV's model names -> mmbench's
FROM_PAPER_MODEL = {v: k for k, v in DISPLAY.items()}

#: mmbench task -> (Gymnasium id used by the paper and its CSV, the paper's label stem,
#: caption name). The one place where the paper's task names meet mmbench's.
PAPER_TASKS = {
    "fetch/PickAndPlace-v4": ("FetchPickAndPlace-v4", "fetch_pick_and_place",
                              "Fetch–PickAndPlace"),
    "fetch/Slide-v4": ("FetchSlide-v4", "fetch_slide", "Fetch–Slide"),
}
FROM_GYM_TASK = {gym: ours for ours, (gym, _, _) in PAPER_TASKS.items()}
#: the paper's MuJoCo figure, panel order
MUJOCO_ORDER = ["mujoco/Hopper-v5", "mujoco/HalfCheetah-v5", "mujoco/Ant-v5",
                "mujoco/Walker2d-v5", "mujoco/Humanoid-v5", "mujoco/InvertedPendulum-v5"]

#: the ``modality`` column: ``any`` (the corrupted modalities are drawn at random, the
#: default) or the one modality that is corrupted. The paper's ablation columns map here.
ANY = "any"
FROM_PAPER_SETTING = {"all modalities": ANY, "image only": "rgb", "depth only": "depth",
                      "point cloud only": "points"}
SETTING_DISPLAY = {v: k for k, v in FROM_PAPER_SETTING.items()}
MODALITY_ORDER = [ANY, "rgb", "image", "depth", "points", "sound"]

FAMILY_DISPLAY = {"gaussian": "Gaussian", "salt_pepper": "Salt-and-Pepper",
                  "patches": "Patch", "puzzle": "Puzzle", "texture": "Texture",
                  "failure": "Failure", "hallucination": "Hallucination"}


def order_models(models: list[str]) -> list[str]:
    """Baselines in the paper's order, unknown models after them, ours last."""
    ms = set(models)
    rest = sorted(m for m in ms if m not in BASELINE_ORDER and m not in OURS_ORDER)
    return ([m for m in BASELINE_ORDER if m in ms] + rest
            + [m for m in OURS_ORDER if m in ms])


def order_modalities(mods: list[str]) -> list[str]:
    known = [m for m in MODALITY_ORDER if m in mods]
    return known + sorted(m for m in mods if m not in MODALITY_ORDER)


def display(model: str, tex: bool = False) -> str:
    """The report's name of a model: the paper's for the built-ins, else the registered
    model's own ``display_name`` (a plugin's metadata), else the name as it is."""
    if tex and model in DISPLAY_TEX:
        return DISPLAY_TEX[model]
    return DISPLAY.get(model) or registered_display(model) or model


def registered_display(model: str) -> str:
    """A registered model's ``display_name`` (empty where none is set or the model is not
    registered here: results from a plugin this machine lacks keep their name)."""
    from mmbench.models import MODELS
    if model not in MODELS.names():
        return ""
    return str(getattr(MODELS.entry(model).obj, "display_name", "") or "")


def task_display(task: str, variant: str = "") -> str:
    name = PAPER_TASKS[task][2] if task in PAPER_TASKS else task.split("/")[-1]
    return name + (f" ({variant})" if variant else "")


def setting_display(modality: str) -> str:
    return SETTING_DISPLAY.get(modality, f"{modality} only")


def family_display(corruption: str) -> str:
    return FAMILY_DISPLAY.get(corruption, corruption)
