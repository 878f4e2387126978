"""The four compared methods (paper section 4.2) and what each one needs.

=============  ==================  =======================  =====================  ================
method         z_t source          observation              frame rendered         policy
=============  ==================  =======================  =====================  ================
sgnav          real Grounder       vector [o_env, z_t]      320x240 every refresh  MlpPolicy
oracle         ground-truth box    vector [o_env, z_t]      none (truth only)      MlpPolicy
no_target      none (null z_t)     vector [o_env, null]     none                   MlpPolicy
vision_only    none, no language   dict {state, image}      84x84 every refresh    MultiInputPolicy
=============  ==================  =======================  =====================  ================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from services.errors import ConfigError

MethodName = Literal["sgnav", "oracle", "no_target", "vision_only"]
METHODS: tuple[str, ...] = ("sgnav", "oracle", "no_target", "vision_only")
#: Method ids as the paper's tables name them (evaluation output uses these).
PAPER_METHOD_IDS: dict[str, str] = {
    "sgnav": "sgnav",
    "oracle": "oracle_ppo",
    "no_target": "no_target_ppo",
    "vision_only": "vision_only_ppo",
}
#: Frame size the grounded and oracle sources work at (width, height in pixels).
GROUNDING_FRAME_SIZE: tuple[int, int] = (320, 240)
#: Camera image size of the Vision-Only policy (width, height in pixels), as in the authors' release.
VISION_IMAGE_SIZE: tuple[int, int] = (84, 84)


@dataclass(frozen=True)
class MethodSpec:
    """What one method needs from the environment and which SB3 policy it uses."""

    name: str
    #: "grounded" | "oracle" | None (no z_t source: the env fills the null state).
    source: Literal["grounded", "oracle"] | None
    observation: Literal["vector", "image"]
    policy: Literal["MlpPolicy", "MultiInputPolicy"]
    #: True if the method reads the operator's description (only SGNav does).
    uses_language: bool


SPECS: dict[str, MethodSpec] = {
    "sgnav": MethodSpec("sgnav", "grounded", "vector", "MlpPolicy", True),
    "oracle": MethodSpec("oracle", "oracle", "vector", "MlpPolicy", False),
    "no_target": MethodSpec("no_target", None, "vector", "MlpPolicy", False),
    "vision_only": MethodSpec("vision_only", None, "image", "MultiInputPolicy", False),
}


def check_method(method: str) -> str:
    """Return ``method`` if it is one of :data:`METHODS`, else raise ``ConfigError``."""
    if method not in METHODS:
        raise ConfigError(f"method {method!r} is unknown: use one of {', '.join(METHODS)}")
    return method


def spec_for(method: str) -> MethodSpec:
    """The :class:`MethodSpec` of ``method`` (``ConfigError`` if unknown)."""
    return SPECS[check_method(method)]
