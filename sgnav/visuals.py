"""Pictures people would rather see than read: top-down trajectories, onboard overlays, videos."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from services.colours import FALLBACK_FILL, STRUCTURE_COLOURS
from services.files import atomic_path
from services.target_state import Z_FIELDS, is_valid

WATER_FILL = "#dbe9f6"
STANDOFF_COLOUR = "#009E73"
OVERLAY_BOX_BGR = (40, 255, 40)


def draw_scene(ax, scene, label_target: bool = False) -> None:
    """Draw a scene from above on matplotlib axes: water bounds, structures, objects, the start pose
    and the instructed target's stand-off region (east-north metres, equal aspect, bounds + margin).

    Args:
        ax: matplotlib axes.
        scene: a ``sim_service.world.Scene``.
        label_target: also annotate the target with its colour and category.
    """
    from matplotlib.patches import Polygon

    water = np.asarray(scene.water_bounds, dtype=float)
    ax.add_patch(Polygon(water, closed=True, facecolor=WATER_FILL, edgecolor="#1f4e79", linewidth=1.2))
    for structure in scene.structures:
        fill = STRUCTURE_COLOURS.get(structure.kind, FALLBACK_FILL)
        ax.add_patch(Polygon(np.asarray(structure.polygon), closed=True, facecolor=fill, edgecolor="#4d4d4d"))
    for obj in scene.objects:
        rgb = scene.palette.get(obj.colour)
        fill = tuple(c / 255.0 for c in rgb) if rgb is not None else FALLBACK_FILL
        outline = obj.outline_world(0.0)
        ax.add_patch(Polygon(outline, closed=True, facecolor=fill, edgecolor="black", lw=0.5, zorder=3))
    target = scene.target()
    xs, ys = target.standoff_region(0.0).exterior.xy
    ax.plot(xs, ys, linestyle="--", color=STANDOFF_COLOUR, linewidth=1.2, zorder=4, label="target stand-off")
    if label_target:
        centre = target.footprint(0.0).centroid
        ax.annotate(
            f"target: {target.colour} {target.category.replace('_', ' ')}",
            (centre.x, centre.y),
            xytext=(6, 6),
            textcoords="offset points",
            fontsize=8,
            zorder=5,
        )
    east, north, _ = scene.start_pose
    ax.plot([east], [north], marker="^", color="black", markersize=7, zorder=6, linestyle="", label="start")
    margin = 0.08 * float(np.ptp(water, axis=0).max())
    ax.set_xlim(water[:, 0].min() - margin, water[:, 0].max() + margin)
    ax.set_ylim(water[:, 1].min() - margin, water[:, 1].max() + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")


def save_figure(fig, path: Path, dpi: float | None = None) -> Path:
    """Write a matplotlib figure to ``path`` atomically (format from the suffix) and close it."""
    import matplotlib.pyplot as plt

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi if dpi is not None else "figure", bbox_inches="tight")
    finally:
        plt.close(fig)
    return Path(path)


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

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    draw_scene(ax, scene, label_target=True)
    for index, trajectory in enumerate(trajectories):
        trajectory = np.asarray(trajectory, dtype=float)
        if len(trajectory):
            label = labels[index] if labels else ("ASV path" if index == 0 else None)
            ax.plot(trajectory[:, 0], trajectory[:, 1], linewidth=1.8, zorder=5, label=label)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    return save_figure(fig, path)


def draw_onboard_overlay(frame: np.ndarray, result, z_t: Sequence[float], step: int) -> np.ndarray:
    """The onboard frame with the grounded box, its phrase and z_t drawn on it (RGB in, RGB out).

    ``result`` is the latest ``GroundingResult`` (its boxes are in the pixels of the frame it grounded,
    which may be smaller than ``frame``) or None.
    """
    import cv2

    canvas = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR)
    height, width = canvas.shape[:2]
    if result is not None and result.target is not None and is_valid(z_t):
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
    text = "z_t " + " ".join(f"{n}={v:.2f}" for n, v in zip(Z_FIELDS, z_t, strict=True))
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
    return cv2.cvtColor(canvas, cv2.COLOR_BGR2RGB)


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
