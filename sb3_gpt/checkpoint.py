"""GPT checkpoints: a directory with ``config.json`` and ``model.safetensors``, safe to load from strangers.

Layout::

    <directory>/
        config.json          format name and version, GPTConfig fields, observation/action space summary,
                             user metadata
        model.safetensors    the GPT's state dict (safetensors.torch.save_file)

Loading parses the safetensors file with the ``safetensors`` library only: no ``torch.load``, no pickle, so no
code from the file ever runs. Saving writes a temporary sibling directory and renames it into place, so a
crash leaves either the old checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import uuid
import warnings
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from sb3_gpt.model import GPT, GPTConfig

FORMAT_NAME = "sb3_gpt.checkpoint"
FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"


class CheckpointError(ValueError):
    """A checkpoint file exists but is unreadable, truncated, corrupt or inconsistent."""


def save_checkpoint(
    model: GPT,
    directory: str | os.PathLike[str],
    observation_space: spaces.Box,
    action_space: spaces.Discrete,
    metadata: dict[str, Any] | None = None,
    *,
    overwrite: bool = False,
) -> Path:
    """Write ``model`` as a checkpoint directory, atomically.

    :param model: the model to save (its ``config`` is recorded)
    :param directory: where the checkpoint goes (missing parent directories are created)
    :param observation_space: the ``Box(N, F)`` or ``Box(K, N, F)`` space the model was trained on
    :param action_space: the ``Discrete(A)`` action space
    :param metadata: JSON-serialisable information to keep (dataset, epochs, metrics, ...)
    :param overwrite: replace an existing checkpoint at ``directory`` (never a directory that is not one)
    :return: the checkpoint directory
    :raises ValueError: if the spaces do not fit the model's config
    :raises FileExistsError: if ``directory`` exists and ``overwrite`` is False
    """
    directory = Path(directory)
    check_spaces(model.config, observation_space, action_space, where="model")
    if directory.exists():
        if not overwrite:
            raise FileExistsError(f"{directory} already exists (pass overwrite=True to replace a checkpoint)")
        if not (directory / CONFIG_FILE).is_file():
            raise FileExistsError(f"{directory} exists and is not a checkpoint; refusing to replace it")
    config = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "gpt_config": asdict(model.config),
        "observation_space": _box_summary(observation_space),
        "action_space": {"n": int(action_space.n)},
        "metadata": dict(metadata or {}),
        "torch_version": torch.__version__,
    }
    config_text = json.dumps(config, indent=2, allow_nan=False)  # fails before writing anything if not JSON
    state = {name: t.detach().cpu().contiguous() for name, t in model.state_dict().items()}

    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = directory.with_name(f".{directory.name}.tmp-{uuid.uuid4().hex}")
    tmp.mkdir()
    try:
        save_file(state, str(tmp / WEIGHTS_FILE), metadata={"format": FORMAT_NAME})
        (tmp / CONFIG_FILE).write_text(config_text + "\n")
        if directory.exists():
            old = directory.with_name(f".{directory.name}.old-{uuid.uuid4().hex}")
            os.replace(directory, old)
            try:
                os.replace(tmp, directory)
            except BaseException:  # also Ctrl-C between the two renames: put the old checkpoint back
                os.replace(old, directory)
                raise
            shutil.rmtree(old, ignore_errors=True)  # the new checkpoint is in place; a leftover is only clutter
        else:
            os.replace(tmp, directory)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return directory


def read_checkpoint_config(directory: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check ``config.json`` without touching the weights.

    :param directory: a checkpoint directory
    :return: the parsed JSON with ``"gpt_config"`` turned into a :class:`GPTConfig`
    :raises FileNotFoundError: if the directory or ``config.json`` is missing
    :raises CheckpointError: if ``config.json`` is not a valid checkpoint config
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"GPT checkpoint directory not found: {directory}")
    path = directory / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"GPT checkpoint is missing {CONFIG_FILE}: {path}")
    try:
        info = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path} is not valid JSON: {e}") from e
    if not isinstance(info, dict) or info.get("format") != FORMAT_NAME:
        raise CheckpointError(f"{path} is not an {FORMAT_NAME} config (no 'format': '{FORMAT_NAME}')")
    if info.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has format_version {info.get('format_version')!r}; this sb3_gpt reads version {FORMAT_VERSION}"
        )
    try:
        known = {f.name for f in fields(GPTConfig)}
        info["gpt_config"] = GPTConfig(**{k: v for k, v in info["gpt_config"].items() if k in known})
        info["action_space"]["n"] = int(info["action_space"]["n"])
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise CheckpointError(f"{path} has an invalid or incomplete config: {e}") from e
    return info


def load_checkpoint(
    directory: str | os.PathLike[str],
    observation_space: spaces.Space | None = None,
    action_space: spaces.Space | None = None,
    *,
    device: str | torch.device = "cpu",
) -> tuple[GPT, dict[str, Any]]:
    """Load a checkpoint written by :func:`save_checkpoint` (safetensors only: nothing is unpickled).

    :param directory: the checkpoint directory
    :param observation_space: if given, checked against the checkpoint: ``Box(N, F)`` or ``Box(K, N, F)`` with
        the same ``(N, F)`` and ``K <= context_length``. The dtype and the ``K`` the checkpoint was saved with are
        not checked; bounds other than the recorded ones give a warning, not an error
    :param action_space: if given, must be ``Discrete`` with the checkpoint's ``n``
    :param device: where to put the weights
    :return: ``(model, info)``: the model in eval mode, and the parsed ``config.json`` (``info["gpt_config"]``
        is the :class:`GPTConfig`, ``info["path"]`` the directory)
    :raises FileNotFoundError: if the directory or one of its two files is missing
    :raises CheckpointError: if a file is corrupt or truncated, or the weights do not fit the config
    :raises ValueError: if the given spaces do not match what the checkpoint expects
    """
    directory = Path(directory)
    info = read_checkpoint_config(directory)
    config: GPTConfig = info["gpt_config"]
    check_spaces(config, observation_space, action_space, where=f"checkpoint {directory}")
    _warn_if_bounds_differ(info.get("observation_space"), observation_space, directory)

    path = directory / WEIGHTS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"GPT checkpoint is missing {WEIGHTS_FILE}: {path}")
    try:
        _check_sizes(config, _tensor_shapes(path), directory / CONFIG_FILE, path)
        state = load_file(str(path), device=str(device))
    except (SafetensorError, OSError, ValueError) as e:
        if isinstance(e, CheckpointError):
            raise
        raise CheckpointError(f"{path} is not a readable safetensors file (corrupt or truncated?): {e}") from e
    broken = [name for name, tensor in state.items() if tensor.is_floating_point() and not tensor.isfinite().all()]
    if broken:  # NaN weights would give NaN Q-values, whose argmax is silently action 0
        raise CheckpointError(f"{path} holds non-finite weights (NaN or inf) in {', '.join(sorted(broken)[:5])}"
                              f"{' ...' if len(broken) > 5 else ''}: expected a trained model's finite weights")
    try:
        model = GPT(config).to(device)
    except (RuntimeError, MemoryError) as e:  # e.g. sizes too large to allocate
        raise CheckpointError(f"{directory / CONFIG_FILE}: cannot build the model it describes: {e}") from e
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"{path} does not hold weights for the architecture in {CONFIG_FILE}: {e}") from e
    info["path"] = str(directory)
    return model.eval(), info


def check_spaces(
    config: GPTConfig, observation_space: spaces.Space | None, action_space: spaces.Space | None, where: str
) -> None:
    """Check that an env's spaces fit a GPT config; ``None`` skips a check.

    :param config: the architecture
    :param observation_space: ``Box(N, F)`` or ``Box(K, N, F)`` with ``K <= config.context_length``
    :param action_space: ``Discrete(config.n_actions)``
    :param where: what the config belongs to, for the error message
    :raises ValueError: saying what ``where`` expects and what it got
    """
    n, f, k_max = config.n_entities, config.n_features, config.context_length
    if observation_space is not None:
        shape = getattr(observation_space, "shape", None)
        ok = (
            isinstance(observation_space, spaces.Box)
            and shape is not None
            and len(shape) in (2, 3)
            and tuple(shape[-2:]) == (n, f)
            and (len(shape) == 2 or 1 <= shape[0] <= k_max)
        )
        if not ok:
            got = f"Box{tuple(shape)}" if isinstance(observation_space, spaces.Box) else repr(observation_space)
            raise ValueError(
                f"{where} expects observations Box({n}, {f}) or Box(K, {n}, {f}) with K <= {k_max} "
                f"(context_length), got {got}"
            )
    if action_space is not None:
        if not isinstance(action_space, spaces.Discrete) or int(action_space.n) != config.n_actions:
            raise ValueError(f"{where} expects actions Discrete({config.n_actions}), got {action_space!r}")


def _tensor_shapes(path: Path) -> dict[str, tuple[int, ...]]:
    """Names and shapes from the safetensors header, reading no tensor data."""
    with safe_open(str(path), framework="pt") as handle:
        return {name: tuple(handle.get_slice(name).get_shape()) for name in handle.keys()}


def _check_sizes(config: GPTConfig, shapes: dict[str, tuple[int, ...]], config_path: Path, weights_path: Path) -> None:
    """Refuse a config that cannot describe the weights before building (and allocating) the model it describes: a
    corrupt or hostile ``config.json`` could otherwise ask for millions of layers or huge widths. Every layer has at
    least one tensor, and each width (``d_model``, the MLP width, ``n_actions``, ``context_length``) is the size of
    some tensor dimension; the exact match is checked once the weights are loaded."""
    layers = config.n_layers + (config.entity_layers if config.vehicle_attention else 0)
    if layers > len(shapes):
        raise CheckpointError(f"{config_path} asks for {layers} layers but {weights_path} holds only {len(shapes)} "
                              "tensors; the config does not describe these weights (corrupt config?)")
    dims = {d for shape in shapes.values() for d in shape}
    widths = {"d_model": config.d_model, "n_actions": config.n_actions, "context_length": config.context_length}
    if layers or not config.vehicle_attention:  # some block (or the flat encoder) has an MLP
        widths["d_model * mlp_ratio"] = config.d_model * config.mlp_ratio
    missing = {name: value for name, value in widths.items() if value not in dims}
    if missing:
        raise CheckpointError(f"{config_path} gives {missing}, but no tensor of {weights_path} has a dimension of that "
                              "size; the config does not describe these weights (corrupt config?)")


def _warn_if_bounds_differ(recorded: Any, observation_space: spaces.Space | None, directory: Path) -> None:
    """Warn when the env's observation bounds are not those the checkpoint recorded: the shapes fit, but features
    scaled differently would give the model inputs unlike those it was trained on."""
    if not isinstance(observation_space, spaces.Box) or not isinstance(recorded, dict):
        return
    env, saved = _box_summary(observation_space), {key: recorded.get(key) for key in ("low", "high")}
    if saved != {key: env[key] for key in ("low", "high")}:
        warnings.warn(f"observation space bounds {_bounds_text(env)} differ from those checkpoint {directory} was "
                      f"saved with, {_bounds_text(saved)} ([min, max] over elements): are the features scaled as in "
                      "training?", stacklevel=3)


def _bounds_text(summary: dict[str, Any]) -> str:
    """``low [min, max], high [min, max]`` of a :func:`_box_summary` (a bound not in that form as recorded)."""
    parts = []
    for key in ("low", "high"):
        bound = summary.get(key)
        ok = isinstance(bound, dict) and bound.keys() >= {"min", "max"}
        parts.append(f"{key} [{bound['min']}, {bound['max']}]" if ok else f"{key} {bound!r}")
    return ", ".join(parts)


def _box_summary(space: spaces.Box) -> dict[str, Any]:
    """Shape, dtype and the range of the bounds (infinite bounds written as strings ``"inf"``, ``"-inf"``)."""
    low, high = np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)
    return {
        "shape": [int(s) for s in space.shape],
        "dtype": str(space.dtype),
        "low": {"min": _json_float(low.min()), "max": _json_float(low.max())},
        "high": {"min": _json_float(high.min()), "max": _json_float(high.max())},
    }


def _json_float(x: float) -> float | str:
    x = float(x)
    return x if math.isfinite(x) else str(x)
