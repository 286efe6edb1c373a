"""The flexible-arm plant (assumed modes, finite elements) and the virtual rig."""
from .model import KINDS, ModelConfig, OutputMap, PlantModel, build_model
from .params import BeamParams, ParameterError

__all__ = ["BeamParams", "KINDS", "ModelConfig", "OutputMap", "ParameterError", "PlantModel", "build_model"]
