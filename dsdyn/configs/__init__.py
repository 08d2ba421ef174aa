"""Stage configurations: frozen dataclasses, one per stage, with named presets."""

from dsdyn.configs.extract_flow import ExtractFlowConfig
from dsdyn.configs.generate_demos import DEMO_PRESETS, GenerateDemosConfig

__all__ = ["DEMO_PRESETS", "ExtractFlowConfig", "GenerateDemosConfig"]
