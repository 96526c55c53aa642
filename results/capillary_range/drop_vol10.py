"""Diagnosis only (issue 3): does a plug whose capillary binding is raised by a LONGER RANGE instead of
a larger force survive the h = 25 cm impact? Tests the energy budget of bond_energy.py with a second
mechanism.

The bridge volume of eq. (13) is multiplied by 10 here (as if an implementation dropped eq. 13's
1/10; VOL itself stays the scenario's 0.2035, the validation of VOL <= 1 untouched): dc 0.129 ->
0.278 mm, F0 unchanged, binding 0.061 -> 0.251 of the impact kinetic energy per grain (bond_energy.py
with VOL 2.035), between the x 3 (0.18, shattered) and x 5 (0.30, survived) surface-tension runs.
`jaxdem.contact.capillary.bridge_volume` and `capillary_range` are patched in this process only
(forces, neighbour range and range check all read them through the module). Otherwise exactly
`results/drop_rest.py OUT 0.1:40:25 0.015`: the cached 5 x 3 mm plug, bonded 5 ms, 15 ms after impact.
Usage: python results/capillary_range/drop_vol10.py OUT [max_time_s (0.015)]
"""
import math
import sys

from jaxdem.contact import capillary as _cap
from jaxdem.scenarios import drop

FACTOR = 10.0
_orig_volume = _cap.bridge_volume


def bridge_volume_x10(r1, r2, vol):
    return FACTOR * _orig_volume(r1, r2, vol)


def capillary_range_x10(r_max, vol, contact_angle):
    return float((1.0 + 0.5 * contact_angle) * (FACTOR * (4.0 / 3.0) * math.pi * 2.0 * r_max**3 * vol / 10.0) ** (1.0 / 3.0))


_cap.bridge_volume = bridge_volume_x10
_cap.capillary_range = capillary_range_x10

out = sys.argv[1]
max_time = float(sys.argv[2]) if len(sys.argv) > 2 else 0.015
rows = drop.sweep(out, cases=[(0.1, 40.0, 25.0)], **{**drop.REDUCED_PLUG, "output_interval": 5e-3, "pair_capacity_factor": 1.3},
                  max_time=max_time, rest_ke_per_grain=1e-12)
for r in rows:
    print(r, flush=True)
