"""dmzoo: a Lightning-based training platform and model zoo for diffusion models in decision making."""

__version__ = "0.1.0"
