"""Algorithms: LightningModules composed from the diffusion, network and guidance blocks."""

from .base import ActionChunkPolicy, PolicyAgent
from .diffusion_bc import DiffusionBC
from .diffusion_policy import DiffusionPolicy
from .export import FORMAT_VERSION, load_export, read_config, save_export
from .registry import ALGORITHMS, algorithm_class, build_algorithm, register_algorithm

__all__ = ["ALGORITHMS", "ActionChunkPolicy", "DiffusionBC", "DiffusionPolicy", "FORMAT_VERSION", "PolicyAgent",
           "algorithm_class", "build_algorithm", "load_export", "read_config", "register_algorithm", "save_export"]
