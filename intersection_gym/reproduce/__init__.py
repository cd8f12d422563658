"""The reproduction of the paper's experiment: presets, stages, metrics and the report (docs/reproduction.md)."""

from intersection_gym.reproduce.pipeline import reproduce
from intersection_gym.reproduce.preset import Preset, PresetError, load_preset, shipped_presets

__all__ = ["Preset", "PresetError", "load_preset", "reproduce", "shipped_presets"]
