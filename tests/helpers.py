"""Small builders shared by the tests."""

import math

import numpy as np

from jaxdem.state import make_state
from jaxdem.walls import make_walls

BOX = dict(box_lo=(-0.01, -0.01, -0.01), box_hi=(0.01, 0.01, 0.01))


def contact_time_scale(r, params):
    """sqrt(m*/Kn) for two equal sand spheres of radius r [s]."""
    m = 4 / 3 * math.pi * r**3 * float(params.density)
    k = float(params.bulk_modulus())
    kn = k * r * 0.5 * float(params.NORMK)
    return math.sqrt(0.5 * m / kn)


def two_spheres(r=0.2e-3, gap=0.02, speed=0.1, dtype="float32", offset=0.0, walls=None, **kw):
    x = np.array([[-r * (1 + gap), 0.0, 0.0], [r * (1 + gap), offset, 0.0]])
    v = np.array([[speed, 0.0, 0.0], [-speed, 0.0, 0.0]])
    return make_state(x, [r, r], velocity=v, walls=walls, dtype=dtype, **BOX, **kw)


def incline(beta_deg):
    b = math.radians(beta_deg)
    normal = (math.sin(b), 0.0, math.cos(b))
    return make_walls(planes=[dict(point=(0, 0, 0), normal=normal)]), np.array(normal)
