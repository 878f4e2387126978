"""Pictures people would rather see than read: top-down trajectories, onboard overlays, videos."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from services.files import atomic_path

#: Scene colour names -> matplotlib colours (plain English names are used across the project).
PLOT_COLOURS = {
    "magenta": "#d0139a",
    "red": "#d62728",
    "green": "#2ca02c",
    "yellow": "#e6c619",
    "white": "#f4f4f4",
    "black": "#222222",
    "blue": "#1f5fbf",
    "orange": "#ff7f0e",
    "grey": "#8c8c8c",
}
STRUCTURE_COLOURS = {
    "land": "#c9b98f",
    "quay": "#9a9a9a",
    "dock": "#8b7355",
    "pier": "#8b7355",
    "berth": "#b0b0b0",
    "breakwater": "#7f7f7f",
}
OVERLAY_BOX_BGR = (40, 255, 40)


def save_topdown_plot(
    scene,
    trajectories: Sequence[np.ndarray],
    path: Path,
    title: str = "",
    labels: Sequence[str] | None = None,
) -> Path:
    """Plot the scene from above (east-north metres) with one or more trajectories; write a PNG atomically.

    Args:
        scene: a ``sim_service.world.Scene``.
        trajectories: arrays of shape (n, 2) of (east, north) positions in metres.
        path: the PNG to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    ax.set_facecolor("#cfe3f2")
    bounds = np.asarray(scene.water_bounds, dtype=float)
    ax.add_patch(Polygon(bounds, closed=True, fill=False, edgecolor="#3a6d99", linewidth=1.5, linestyle="--"))
    for structure in scene.structures:
        ax.add_patch(
            Polygon(
                np.asarray(structure.polygon),
                closed=True,
                facecolor=STRUCTURE_COLOURS.get(structure.kind, "#999999"),
                edgecolor="#555555",
            )
        )
    for obj in scene.objects:
        footprint = obj.footprint(0.0)
        xs, ys = footprint.exterior.xy
        colour = PLOT_COLOURS.get(obj.colour, "#999999")
        ax.fill(xs, ys, facecolor=colour, edgecolor="black", linewidth=0.6, zorder=3)
        if obj.id == scene.target_id:
            centre = footprint.centroid
            region_x, region_y = obj.standoff_region(0.0).exterior.xy
            ax.plot(
                region_x,
                region_y,
                color="#0a7d0a",
                linewidth=2,
                linestyle=":",
                zorder=4,
                label="target stand-off",
            )
            ax.annotate(
                f"target: {obj.colour} {obj.category.replace('_', ' ')}",
                (centre.x, centre.y),
                xytext=(6, 6),
                textcoords="offset points",
                fontsize=8,
                zorder=5,
            )
    start = scene.start_pose
    ax.plot(start[0], start[1], marker="^", markersize=10, color="black", zorder=6, label="start")
    for index, trajectory in enumerate(trajectories):
        trajectory = np.asarray(trajectory, dtype=float)
        if len(trajectory):
            label = labels[index] if labels else ("ASV path" if index == 0 else None)
            ax.plot(trajectory[:, 0], trajectory[:, 1], linewidth=1.8, zorder=5, label=label)
    ax.set_xlim(bounds[:, 0].min() - 5, bounds[:, 0].max() + 5)
    ax.set_ylim(bounds[:, 1].min() - 5, bounds[:, 1].max() + 5)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def draw_onboard_overlay(frame: np.ndarray, result, z_t: Sequence[float], step: int) -> np.ndarray:
    """The onboard frame with the grounded box, its phrase and z_t drawn on it (RGB in, RGB out).

    ``result`` is the latest ``GroundingResult`` (its boxes are in the pixels of the frame it grounded,
    which may be smaller than ``frame``) or None.
    """
    import cv2

    canvas = np.ascontiguousarray(frame[:, :, ::-1].copy())
    height, width = canvas.shape[:2]
    if result is not None and result.target is not None and z_t[0] > 0.5:
        scale_x = width / result.image.width
        scale_y = height / result.image.height
        x1, y1, x2, y2 = result.target.box
        p1 = (int(x1 * scale_x), int(y1 * scale_y))
        p2 = (int(x2 * scale_x), int(y2 * scale_y))
        cv2.rectangle(canvas, p1, p2, OVERLAY_BOX_BGR, 2)
        label = f"{result.target.phrase} {result.target.score:.2f}"
        (text_w, text_h), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        origin = (max(0, min(p1[0], width - text_w - 4)), max(text_h + 6, p1[1] - 6))
        # A dark plate under the phrase keeps it legible against sky and water alike.
        cv2.rectangle(
            canvas,
            (origin[0] - 2, origin[1] - text_h - 4),
            (origin[0] + text_w + 2, origin[1] + 4),
            (0, 0, 0),
            -1,
        )
        cv2.putText(canvas, label, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.5, OVERLAY_BOX_BGR, 1, cv2.LINE_AA)
    names = ("chi", "x", "y", "w", "h", "rho", "q", "eta")
    text = "z_t " + " ".join(f"{n}={v:.2f}" for n, v in zip(names, z_t, strict=True))
    cv2.rectangle(canvas, (0, height - 22), (width, height), (0, 0, 0), -1)
    cv2.putText(
        canvas,
        f"step {step}  {text}",
        (6, height - 7),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.42,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return canvas[:, :, ::-1]


def write_video(frames: Sequence[np.ndarray], path: Path, fps: int = 10) -> Path:
    """Write RGB frames as MP4 (H.264 through imageio-ffmpeg) or GIF, by the path's suffix, atomically."""
    import imageio.v2 as imageio

    path = Path(path)
    with atomic_path(path) as tmp:
        if path.suffix == ".gif":
            # GIFs grow fast: every second frame at half size keeps the file small.
            imageio.mimsave(
                tmp, [frame[::2, ::2] for frame in frames[::2]], format="GIF", duration=2.0 / fps, loop=0
            )
        else:
            writer = imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", macro_block_size=16)
            try:
                for frame in frames:
                    writer.append_data(np.ascontiguousarray(frame))
            finally:
                writer.close()
    return path
