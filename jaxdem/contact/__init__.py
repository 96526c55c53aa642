"""Contact laws, each a pure function of arrays (SI units), in the order the force is assembled.

normal -> tangential -> rolling -> capillary; `geometry` and `mixing` feed them; `model` chains
them; `laws` is the static table saying which law fills each slot (`Config.laws`).
"""

from .capillary import (bridge_volume, capillary_force, capillary_force_rabinovich, capillary_force_wall,
                        capillary_radius, capillary_range, capillary_work, immersion_distance, liquid_volume,
                        rupture_distance, vol_from_saturation, vol_from_void_ratio, wall_bridge_volume,
                        wall_capillary_radius, wall_rupture_distance)
from .geometry import ContactGeometry, sphere_point, sphere_sphere
from .laws import (CAPILLARY, CAPILLARY_WALL, NORMAL, REGISTRIES, ROLLING, ROLLING_WALL, TANGENTIAL, WALL_SLIDING,
                   CapillaryLaw, Laws, NormalLaw, RollingLaw, TangentialLaw, WallCapillaryLaw, WallRollingLaw,
                   WallSlidingLaw, as_laws, check_params)
from .mixing import ContactMix, mix_particle_particle, mix_particle_wall, sphere_inertia, sphere_mass
from .model import ContactResult, evaluate, history_spec, zero_history
from .normal import normal_damping_coefficient, normal_force, normal_stiffness, restitution_coefficient
from .rolling import rolling_radius, rolling_stiffness, rolling_torque, rolling_torque_constant
from .tangential import rotate_to_tangent_plane, tangential_force

__all__ = [
    "liquid_volume", "bridge_volume", "capillary_force", "capillary_radius", "capillary_range", "capillary_work", "immersion_distance",
    "rupture_distance",
    "vol_from_saturation", "vol_from_void_ratio", "capillary_force_rabinovich", "capillary_force_wall",
    "wall_bridge_volume", "wall_capillary_radius", "wall_rupture_distance",
    "ContactGeometry", "sphere_point", "sphere_sphere",
    "Laws", "as_laws", "check_params", "NORMAL", "TANGENTIAL", "ROLLING", "ROLLING_WALL", "WALL_SLIDING", "CAPILLARY",
    "CAPILLARY_WALL", "REGISTRIES", "NormalLaw", "TangentialLaw", "RollingLaw", "WallRollingLaw", "WallSlidingLaw",
    "CapillaryLaw", "WallCapillaryLaw",
    "ContactMix", "mix_particle_particle", "mix_particle_wall", "sphere_inertia", "sphere_mass",
    "ContactResult", "evaluate", "history_spec", "zero_history",
    "normal_damping_coefficient", "normal_force", "normal_stiffness", "restitution_coefficient",
    "rolling_radius", "rolling_stiffness", "rolling_torque", "rolling_torque_constant",
    "rotate_to_tangent_plane", "tangential_force",
]
