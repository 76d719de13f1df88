"""docs/fetch_points_select.png: one rendered step's cloud under each points_select option,
coloured by segmentation class (128x128, paper preset, reset seed 0, 1024 points).

    .venv/bin/python scripts/fetch_points_picture.py [out.png]
"""
import sys

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mmbench.tasks import TASKS
from mmbench.tasks.fetch import CLASS_NAMES, GOAL, OBJECT, OTHER, POINTS_SELECT, ROBOT, TABLE

COLOURS = {TABLE: "#b0b0b0", OBJECT: "#ff7f0e", GOAL: "#d62728", ROBOT: "#1f77b4",
           OTHER: "#000000"}
names = ["fetch/PickAndPlace-v4", "fetch/Slide-v4"]
fig = Figure(figsize=(4.2 * (1 + len(POINTS_SELECT)), 4.0 * len(names)), dpi=110)
FigureCanvasAgg(fig)
for r, name in enumerate(names):
    for c, sel in enumerate(POINTS_SELECT):
        env = TASKS.get(name)(image_size=128, points=1024, points_select=sel)
        obs, _ = env.reset(seed=0)
        if c == 0:
            cols = 1 + len(POINTS_SELECT)
            ax = fig.add_subplot(len(names), cols, r * cols + 1)
            ax.imshow(obs["rgb"].transpose(1, 2, 0))
            ax.set_title(f"{name} RGB (seed 0)", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
        pix = env._last_pixels
        ok = pix >= 0
        cls = env._last_labels.reshape(-1)[pix[ok]]
        pts = obs["points"][ok, :3]
        ax = fig.add_subplot(len(names), 1 + len(POINTS_SELECT),
                             r * (1 + len(POINTS_SELECT)) + 2 + c, projection="3d")
        for k, col in COLOURS.items():
            m = cls == k
            if m.any():
                big = k in (OBJECT, GOAL)
                ax.scatter(pts[m, 0], pts[m, 1], pts[m, 2], s=9 if big else 2, c=col,
                           label=f"{CLASS_NAMES[k]} {int(m.sum())}", depthshade=False)
        box = env.crop
        ax.set_xlim(box[0, 0], box[1, 0])
        ax.set_ylim(box[0, 1], box[1, 1])
        ax.set_zlim(box[0, 2], box[1, 2])
        ax.view_init(elev=22, azim=-48)
        ax.set_title(f"points_select = {sel!r}: {int(ok.sum())} points, "
                     f"{int((~ok).sum())} padding", fontsize=9)
        ax.legend(fontsize=7, loc="upper left", markerscale=2)
        ax.tick_params(labelsize=6)
        env.close()
fig.tight_layout()
fig.savefig(sys.argv[1])
print(sys.argv[1])
