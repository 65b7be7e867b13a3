"""The generative core, plain PyTorch: VP diffusion (DDPM/DDIM/DPM-Solver/DPM-Solver++), EDM,
rectified flow and consistency models behind one ``loss`` / ``sample`` interface."""

from .base import DiffusionModel, Guidance, SampleOutput, WarmStart
from .consistency import ConsistencyModel
from .edm import EDMDiffusion, karras_sigmas
from .flow import RectifiedFlow
from .schedules import CosineSchedule, DiscreteSchedule, LinearSchedule, NoiseSchedule, make_schedule
from .timesteps import STEP_SCHEDULES, continuous_times, discrete_levels
from .vp import VP_SOLVERS, VPDiffusion

FAMILIES = {"vp": VPDiffusion, "edm": EDMDiffusion, "rectified_flow": RectifiedFlow, "consistency": ConsistencyModel}

__all__ = [
    "ConsistencyModel", "CosineSchedule", "DiffusionModel", "DiscreteSchedule", "EDMDiffusion", "FAMILIES",
    "Guidance", "LinearSchedule", "NoiseSchedule", "RectifiedFlow", "STEP_SCHEDULES", "SampleOutput",
    "VPDiffusion", "VP_SOLVERS", "WarmStart", "continuous_times", "discrete_levels", "karras_sigmas",
    "make_schedule",
]
