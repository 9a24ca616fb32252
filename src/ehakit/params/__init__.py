"""Validated parameter sets: the truth rig, the controller's model, their presets, and the
types a controller declares its tuning with."""

from ehakit.params.presets import PRESETS, load_rig
from ehakit.params.rig import ModelParams, PlantParams, Rig, SensorParams, TimingParams
from ehakit.params.search import L_RATIO, Gain, around
from ehakit.params.spec import ParameterError, spec

__all__ = [
    "L_RATIO",
    "PRESETS",
    "Gain",
    "ModelParams",
    "ParameterError",
    "PlantParams",
    "Rig",
    "SensorParams",
    "TimingParams",
    "around",
    "load_rig",
    "spec",
]
