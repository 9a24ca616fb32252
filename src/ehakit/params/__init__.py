"""Validated parameter sets: the truth rig, the controller's model, and their presets."""

from ehakit.params.presets import PRESETS, load_rig
from ehakit.params.rig import ModelParams, PlantParams, Rig, SensorParams, TimingParams
from ehakit.params.spec import ParameterError

__all__ = [
    "PRESETS",
    "ModelParams",
    "ParameterError",
    "PlantParams",
    "Rig",
    "SensorParams",
    "TimingParams",
    "load_rig",
]
