"""Training scenes of the lite models: the clean split and scene-level domain randomisation.

Clean split (issue 11 item 4): the lite models see only

  * Layout A (Layouts B-D are held out: they exist to test generalisation to other harbours),
  * ``distractors="none"`` (the Exp-3 distractor sets are evaluation scenes),
  * both scene protocols (``paper`` and ``randomised``),
  * scene seeds in ``[TRAIN_SEED_MIN, TRAIN_SEED_MAX)``, below the evaluation episode seeds
    (``sgnav.evaluation`` seeds episodes from 1,000,000 up; ``tests/test_grounding_lite_train.py``
    checks the two ranges never meet),

and never a photograph. Look-alikes of the Exp-3 sets (a yellow tug beside a yellow patrol boat)
come instead from randomised colours: every object's paint is redrawn per scene with probability
``RECOLOUR_SHARE``, so same-coloured neighbours, overlapping in view, are common.

Scene-level randomisation also draws the sun, haze, sea state, a jittered palette and the camera
(field of view, mount height, pitch); image-level randomisation is :mod:`.augment`.
"""

from __future__ import annotations

import math

import numpy as np

#: The only layout the lite models train on.
TRAIN_LAYOUTS: tuple[str, ...] = ("A",)
#: The only distractor set the lite models train on.
TRAIN_DISTRACTORS = "none"
#: Scene protocols trained on.
TRAIN_PROTOCOLS: tuple[str, ...] = ("paper", "randomised")
#: Training scene seeds are drawn from this half-open range ...
TRAIN_SEED_MIN = 10_000
#: ... whose end lies at or below every evaluation seed (``sgnav.evaluation.EVAL_SEED_BASE``).
TRAIN_SEED_MAX = 1_000_000
#: Share of objects whose paint is redrawn per scene, and the colour classes drawn from.
RECOLOUR_SHARE = 0.5
#: Palette variants (a jittered RGB per colour name): a few, so the renderer's model cache stays small.
PALETTE_VARIANTS = 6
PALETTE_JITTER = 14
#: Appearance ranges: sun elevation (deg), wave amplitude (m), haze extinction (1/m).
SUN_ELEVATION_DEG = (3.0, 75.0)
WAVE_AMPLITUDE_M = (0.0, 0.55)
HAZE_PER_M = (0.0, 0.012)
#: Camera ranges: horizontal field of view (deg), mount height (m), pitch (deg); a few variants.
CAMERA_VARIANTS = (
    {"hfov_deg": 80.0, "mount_height_m": 1.5, "pitch_deg": -3.0},  # the simulator's own camera
    {"hfov_deg": 62.0, "mount_height_m": 1.2, "pitch_deg": -1.0},
    {"hfov_deg": 95.0, "mount_height_m": 2.2, "pitch_deg": -6.0},
    {"hfov_deg": 72.0, "mount_height_m": 1.0, "pitch_deg": 1.5},
)
#: Share of scenes seen through the simulator's own camera.
NOMINAL_CAMERA_SHARE = 0.5


def check_training_seed(seed: int) -> int:
    """``seed`` if it lies in the training range, else an AssertionError (an internal invariant)."""
    assert TRAIN_SEED_MIN <= seed < TRAIN_SEED_MAX, f"scene seed {seed} outside the training range"
    return seed


def draw_scene(rng: np.random.Generator, task: int):
    """One training scene: Layout A, no Exp-3 distractors, a protocol and seed of the training split,
    randomised appearance, palette and paint.

    Args:
        rng: seeded generator (the scene's draw).
        task: 1, 2 or 3 (which object is the instructed target; every scene holds all three).

    Returns:
        A ``sim_service.world.Scene``.
    """
    from sim_service.world import build_scene

    layout = TRAIN_LAYOUTS[int(rng.integers(len(TRAIN_LAYOUTS)))]
    protocol = TRAIN_PROTOCOLS[int(rng.integers(len(TRAIN_PROTOCOLS)))]
    seed = check_training_seed(int(rng.integers(TRAIN_SEED_MIN, TRAIN_SEED_MAX)))
    scene = build_scene(task, layout, TRAIN_DISTRACTORS, seed=seed, protocol=protocol)
    assert scene.layout in TRAIN_LAYOUTS and scene.distractors == TRAIN_DISTRACTORS
    return randomise(scene, rng)


def randomise(scene, rng: np.random.Generator):
    """The scene with drawn sun, haze and sea state, a palette variant and redrawn paint."""
    appearance = scene.appearance.model_copy(
        update={
            "sun_azimuth_rad": float(rng.uniform(-math.pi, math.pi)),
            "sun_elevation_rad": math.radians(float(rng.uniform(*SUN_ELEVATION_DEG))),
            "wave_amplitude_m": float(rng.uniform(*WAVE_AMPLITUDE_M)),
            "haze_density_per_m": float(rng.uniform(*HAZE_PER_M)),
        }
    )
    palette = palette_variant(scene.palette, int(rng.integers(PALETTE_VARIANTS)))
    names = sorted(palette)
    objects = []
    for obj in scene.objects:
        if rng.uniform() < RECOLOUR_SHARE:
            obj = obj.model_copy(update={"colour": names[int(rng.integers(len(names)))]})
        objects.append(obj)
    return scene.model_copy(update={"appearance": appearance, "palette": palette, "objects": objects})


def palette_variant(
    palette: dict[str, tuple[int, int, int]], variant: int
) -> dict[str, tuple[int, int, int]]:
    """Variant ``variant`` of a palette: each colour's RGB moved by a fixed seeded jitter (0: unchanged)."""
    if variant == 0:
        return dict(palette)
    rng = np.random.default_rng([variant, 7])
    out = {}
    for name in sorted(palette):
        rgb = np.asarray(palette[name], np.float64) + rng.uniform(-PALETTE_JITTER, PALETTE_JITTER, 3)
        out[name] = tuple(int(v) for v in np.clip(rgb, 0, 255))
    return out


def draw_camera(rng: np.random.Generator) -> int:
    """Index into CAMERA_VARIANTS of a scene's camera."""
    if rng.uniform() < NOMINAL_CAMERA_SHARE:
        return 0
    return int(rng.integers(1, len(CAMERA_VARIANTS)))
