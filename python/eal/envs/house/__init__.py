"""The embedded procedural house simulator (MuJoCo)."""

from eal.envs.house.env import HORIZONS_DEG, HouseEnv
from eal.envs.house.generator import CLASS_NAMES, GRID, House, generate_house

__all__ = ["CLASS_NAMES", "GRID", "HORIZONS_DEG", "House", "HouseEnv", "generate_house"]
