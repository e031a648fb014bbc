"""timeline.png: a Gantt chart of one run along sim time.

Rows, top to bottom: arm motion (each move, labelled by what it was), sensing (from the request
to the detection), planning (from the request to the answer), waiting (the arm standing still
for sensing or planning), then one row per pick with its phases. Overlap, or its absence, is
visible at a glance: in async mode the sensing and planning bars sit under motion bars.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files only; no display is needed or wanted

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

PHASE_COLORS = {
    "starting": "#bbbbbb", "sense": "#4c72b0", "plan_descend": "#8172b2", "descend": "#55a868",
    "grasp": "#c44e52", "lift": "#64b5cd", "transfer": "#dd8452", "place": "#ccb974",
    "release": "#937860", "raise": "#8da0cb", "return": "#da8bc3", "retreat": "#8c8c8c",
}
MOTION_COLORS = {"descend": "#55a868", "lift": "#64b5cd", "transfer": "#dd8452",
                 "place": "#ccb974", "raise": "#8da0cb", "return": "#da8bc3",
                 "retreat": "#8c8c8c", "to source": "#bbbbbb"}
WAIT_COLOR = "#222222"
RESULT_MARK = {"transferred": "", "no_seal": " no seal", "dropped": " dropped",
               "plan_failed": " plan failed"}


def write_timeline(result: dict, path: str) -> None:
    """Draw ``result`` (report.json's content) into ``path`` (PNG)."""
    picks = result.get("picks", [])
    rows = [("arm motion", [(a, b, MOTION_COLORS.get(label, "#555555"))
                            for a, b, label in result.get("motion", [])]),
            ("sensing", [(a, b, "#4c72b0") for a, b in result.get("sensing", [])]),
            ("planning", [(a, b, "#8172b2") for a, b in result.get("planning", [])]),
            ("arm waiting", [(a, b, WAIT_COLOR) for p in picks for _, a, b in p.get("waits", [])])]
    for pick in picks:
        name = f"pick {pick['index']} {pick.get('object_name', '')}" \
            f"{RESULT_MARK.get(pick.get('result', ''), ' ' + pick.get('result', ''))}"
        rows.append((name, [(a, b, PHASE_COLORS.get(phase, "#555555"))
                            for phase, a, b in pick.get("phases", []) if b is not None]))
    height = 1.2 + 0.28 * len(rows)
    figure, axes = plt.subplots(figsize=(14, height))
    for row, (_, bars) in enumerate(rows):
        spans = [(a, max(b - a, 1e-3)) for a, b, _ in bars]
        if spans:
            axes.broken_barh(spans, (row - 0.4, 0.8), facecolors=[c for *_, c in bars],
                             edgecolor="none")
    axes.set_yticks(range(len(rows)), [name for name, _ in rows], fontsize=7)
    axes.invert_yaxis()
    axes.axhline(3.5, color="black", linewidth=0.6)
    axes.set_xlabel("sim time [s]")
    axes.grid(axis="x", alpha=0.3)
    summary = (f"{result.get('mode', '')} mode, seed {result.get('seed', '')}: "
               f"{result.get('objects_transferred', 0)}/{result.get('objects_total', 0)} "
               f"transferred, {_number(result.get('picks_per_hour'))} picks/h, idle fraction "
               f"{_number(result.get('idle_fraction'), 3)}, mean cycle "
               f"{_number(result.get('mean_cycle_s'), 2)} s (ideal "
               f"{_number(result.get('ideal_cycle_s'), 2)} s)")
    axes.set_title(summary, fontsize=9)
    axes.legend(handles=[Patch(color=c, label=p) for p, c in PHASE_COLORS.items()]
                + [Patch(color=WAIT_COLOR, label="arm waiting")],
                loc="upper center", bbox_to_anchor=(0.5, -0.9 / height), ncol=13, fontsize=7,
                frameon=False)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def _number(value, digits: int = 0) -> str:
    return "-" if value is None else f"{value:.{digits}f}"
