"""Markdown table of a drop sweep's pile heights next to the paper's Table 2 and Table 5.

Reads SWEEP_DIR/history.json (results/drop_history.py) and prints, per case, H at the centre at
the last frame and 5 ms before it, H / plug height, and the paper's values for the full 8 mm plug
with their H / 8 mm. Usage: python results/drop_table.py SWEEP_DIR [plug_height_mm (3.0)]
"""
import json
import os
import re
import sys

from jaxdem.scenarios.drop import PAPER_EXPERIMENT_MM, PAPER_LSDYNA_MM

root = sys.argv[1]
plug = float(sys.argv[2]) if len(sys.argv) > 2 else 3.0
hist = json.load(open(os.path.join(root, "history.json")))
rows = []
for folder, h in hist.items():
    s, a, hh = (float(v) for v in re.match(r"S([\d.]+)_theta([\d.]+)_h([\d.]+)", folder).groups())
    last = h[-1]
    before = min(h, key=lambda f: abs(f["t_ms"] - (last["t_ms"] - 5.0)))
    rows.append((hh, a != 40.0, s, a, last, before))
rows.sort(key=lambda r: (r[0], r[1], r[2], r[3]))
print("| h [cm] | S | theta [deg] | H at t_end [mm] (t_end) | H 5 ms earlier [mm] | H / plug | LS-DYNA Table 5 [mm] (H / 8 mm) | experiment Table 2 [mm] (H / 8 mm) |")
print("|---|---|---|---|---|---|---|---|")
for hh, _, s, a, last, before in rows:
    ls = PAPER_LSDYNA_MM.get((s, a, hh))
    ex = PAPER_EXPERIMENT_MM.get((s, a, hh))
    print(f"| {hh:g} | {s:g} | {a:g} | {last['H_mm']:.2f} ({last['t_ms']:.1f} ms) | {before['H_mm']:.2f} ({before['t_ms']:.1f} ms) | "
          f"{last['H_mm'] / plug:.2f} | " + (f"{ls:.1f} ({ls / 8:.2f})" if ls else "-") + " | "
          + (f"{ex[0]:.1f} +- {ex[1]:.1f} ({ex[0] / 8:.2f})" if ex else "-") + " |")
