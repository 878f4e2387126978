"""Policies of the four methods: environment set-up, network shapes, and safe checkpoint loading.

Checkpoints are stable-baselines3 PPO zips. A zip holds ``data`` (JSON; non-JSON entries such as the
observation space are cloudpickle blobs) and the weights (``policy.pth``, a torch state dict).
:func:`safe_load` never unpickles: every cloudpickle entry is replaced by an object rebuilt from this
code (spaces, policy class and keyword arguments), and the weights are read with
``torch.load(weights_only=True)``. A tampered zip can therefore carry wrong numbers, not code.
"""

from __future__ import annotations

import functools
import json
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from control_client.methods import VISION_IMAGE_SIZE, check_method, spec_for
from services.errors import ConfigError, ModelNotFoundError

if TYPE_CHECKING:
    import gymnasium
    from stable_baselines3 import PPO

    from sim_service.env import EnvConfig

#: Shipped checkpoints, one set per training protocol: ``{protocol}/{method}_seed{seed}.zip`` and
#: ``{protocol}/manifest.json``.
CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
#: The training protocol whose shipped policies run when none is named.
DEFAULT_POLICY_PROTOCOL = "paper"
#: Hidden layers of the policy and value networks (paper/authors: 256-256 tanh).
NET_ARCH: tuple[int, ...] = (256, 256)
#: Width of the Vision-Only image embedding (after the small CNN).
CNN_FEATURES = 128


def checkpoint_name(method: str, seed: int) -> str:
    """File name of a checkpoint, e.g. ``sgnav_seed0.zip``."""
    return f"{check_method(method)}_seed{int(seed)}.zip"


def env_config_for(method: str, **overrides: Any) -> EnvConfig:
    """The environment configuration ``method`` trains and runs with.

    Args:
        method: One of ``METHODS``; Vision-Only gets ``observation="image"`` at 84x84, the others
            ``observation="vector"``.
        **overrides: Any ``EnvConfig`` field (e.g. ``layout="B"``, ``tasks=(3,)``, ``distractors="all"``).
    """
    from services.config import validate
    from sim_service.env import EnvConfig

    spec = spec_for(method)
    data: dict[str, Any] = {"observation": spec.observation}
    if spec.observation == "image":
        data["image_size"] = VISION_IMAGE_SIZE
    data.update(overrides)
    return validate(EnvConfig, data, f"environment of method {method!r}")


def policy_kwargs_for(method: str) -> dict[str, Any]:
    """SB3 ``policy_kwargs``: 256-256 tanh actor and critic; a small CNN for Vision-Only images."""
    import torch.nn as nn

    kwargs: dict[str, Any] = {
        "net_arch": {"pi": list(NET_ARCH), "vf": list(NET_ARCH)},
        "activation_fn": nn.Tanh,
    }
    if spec_for(method).observation == "image":
        from control_client.vision import StateImageExtractor

        kwargs["features_extractor_class"] = StateImageExtractor
        kwargs["features_extractor_kwargs"] = {"cnn_features": CNN_FEATURES}
    return kwargs


@functools.lru_cache(maxsize=8)
def spaces_for(method: str) -> tuple[gymnasium.Space, gymnasium.Space]:
    """(observation space, action space) of ``method``'s environment, read from a fresh env."""
    from sim_service.env import HarbourEnv

    env = HarbourEnv(env_config_for(method))
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def shipped_checkpoint_dir(protocol: str = DEFAULT_POLICY_PROTOCOL) -> Path:
    """The shipped checkpoints trained on scene protocol ``protocol`` (``paper`` or ``randomised``).

    Raises:
        ConfigError: Unknown protocol.
    """
    from sim_service.world_data import PROTOCOLS

    if protocol not in PROTOCOLS:
        raise ConfigError(f"policy protocol {protocol!r} is unknown: use one of {', '.join(PROTOCOLS)}")
    return CHECKPOINT_DIR / protocol


#: ``EnvConfig`` fields that change what a trained policy observes, or how its commands act (the speed
#: governor beneath it): a set trained with any of them in its run records' ``env`` is evaluated and
#: demonstrated with the same values.
OBSERVATION_ENV_KEYS: tuple[str, ...] = ("sensor", "camera", "refresh_interval", "governor")


def observation_settings(checkpoint_dir: Path) -> dict[str, Any]:
    """The ``EnvConfig`` overrides that the policies in ``checkpoint_dir`` observe through.

    Read from the run records (``{method}_seed{seed}.json``) beside the zips: their ``env`` entries of
    :data:`OBSERVATION_ENV_KEYS`. Records that leave a key out trained with its default. A folder without
    records gives no overrides.

    Raises:
        ConfigError: The records disagree on a key (one set must be observed one way).
    """
    settings: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for record_path in sorted(Path(checkpoint_dir).glob("*_seed*.json")):
        try:
            env = json.loads(record_path.read_text(encoding="utf-8")).get("env") or {}
        except (OSError, ValueError) as error:
            raise ConfigError(f"run record {record_path} is unreadable: {error}") from error
        for key in OBSERVATION_ENV_KEYS:
            value = env.get(key)
            if key in settings and settings[key] != value:
                raise ConfigError(
                    f"the checkpoints in {checkpoint_dir} observe through different {key!r} settings: "
                    f"{sources[key]} has {settings[key]!r}, {record_path.name} has {value!r}"
                )
            settings.setdefault(key, value)
            sources.setdefault(key, record_path.name)
    return {key: value for key, value in settings.items() if value is not None}


def checkpoint_path(
    method: str, seed: int, checkpoint_dir: Path | None = None, protocol: str = DEFAULT_POLICY_PROTOCOL
) -> Path:
    """Where the checkpoint of ``method`` and ``seed`` lives: in ``checkpoint_dir``, else in the
    shipped set trained on ``protocol``."""
    folder = Path(checkpoint_dir) if checkpoint_dir is not None else shipped_checkpoint_dir(protocol)
    return folder / checkpoint_name(method, seed)


def load_policy(
    method: str,
    seed: int,
    checkpoint_dir: Path | None = None,
    device: str = "cpu",
    protocol: str = DEFAULT_POLICY_PROTOCOL,
) -> PPO:
    """Load the trained PPO policy of ``method`` and ``seed`` (safely, see :func:`safe_load`).

    Args:
        method: One of ``METHODS``.
        seed: The training seed.
        checkpoint_dir: A directory of ``{method}_seed{seed}.zip``; None: the shipped set of ``protocol``.
        device: Torch device.
        protocol: Which shipped set (the scene protocol it was trained on) when ``checkpoint_dir`` is None.

    Raises:
        ModelNotFoundError: No such checkpoint; the message says how to train one.
    """
    path = checkpoint_path(method, seed, checkpoint_dir, protocol)
    if not path.is_file():
        raise ModelNotFoundError(
            f"no checkpoint for method {method!r} seed {seed} at {path}: train one with "
            f"`sgnav train --method {method} --seed {seed} --protocol {protocol} --out DIR` and pass that "
            "DIR as the checkpoint dir"
        )
    return safe_load(path, method, device=device)


def safe_load(path: Path, method: str, device: str = "cpu", **overrides: Any) -> PPO:
    """Load an SB3 PPO zip without unpickling anything from it.

    Args:
        path: The ``.zip`` file.
        method: The method it was trained for: decides the spaces, policy class and network shape.
        device: Torch device.
        **overrides: Replacements for saved attributes (e.g. ``learning_rate``, ``clip_range`` when the
            model goes on training; schedules are not restored from the file).

    Raises:
        ModelNotFoundError: ``path`` is not a readable SB3 zip.
        ConfigError: Its weights do not fit ``method``'s network.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.save_util import load_from_zip_file

    spec = spec_for(method)
    try:
        with zipfile.ZipFile(path) as archive:
            raw = json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as error:
        raise ModelNotFoundError(
            f"{path} is not a stable-baselines3 zip ({error}); retrain or re-download it"
        ) from None
    observation_space, action_space = spaces_for(method)
    from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy

    known: dict[str, Any] = {
        "observation_space": observation_space,
        "action_space": action_space,
        "policy_class": MultiInputActorCriticPolicy
        if spec.policy == "MultiInputPolicy"
        else ActorCriticPolicy,
        "policy_kwargs": policy_kwargs_for(method),
        "learning_rate": 3e-4,
        "lr_schedule": None,
        "clip_range": 0.2,
        "clip_range_vf": None,
    }
    known.update(overrides)
    # Every cloudpickled entry is replaced; those not needed for inference become None.
    custom = {
        key: known.get(key)
        for key, value in raw.items()
        if isinstance(value, dict) and ":serialized:" in value
    }
    custom.update({key: value for key, value in known.items() if key in raw or key in overrides})
    data, params, _ = load_from_zip_file(path, custom_objects=custom, device=device, print_system_info=False)
    model = PPO(policy=known["policy_class"], env=None, device=device, _init_setup_model=False)
    model.__dict__.update(data)
    model._setup_model()
    try:
        model.policy.load_state_dict(params["policy"])
        if "policy.optimizer" in params:
            model.policy.optimizer.load_state_dict(params["policy.optimizer"])
    except (KeyError, RuntimeError, ValueError) as error:
        first = str(error).splitlines()[0]
        raise ConfigError(f"{path}: weights do not fit the {method!r} policy network ({first})") from None
    return model


def strip_optimizer(path: Path) -> None:
    """Rewrite an SB3 zip without its optimizer state (2/3 of an MLP zip), atomically.

    The shipped checkpoints are for inference and evaluation; training resumes from the full
    periodic checkpoints in the run directory instead.
    """
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    with zipfile.ZipFile(path) as source, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as target:
        for item in source.infolist():
            if item.filename != "policy.optimizer.pth":
                target.writestr(item, source.read(item.filename))
    tmp.replace(path)
