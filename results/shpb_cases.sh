#!/bin/bash
# The paper's four SHPB cases (one prepared specimen, cached), then the dry case at full scale.
. .venv/bin/activate
scale=${1:-small}
set -x
jaxdem run shpb --scale $scale --out runs/shpb_$scale/dry_fricr0.1 --set fricr=0.1
jaxdem run shpb --scale $scale --out runs/shpb_$scale/dry_fricr0.3 --set fricr=0.3
jaxdem run shpb --scale $scale --out runs/shpb_$scale/dry_fricr0.01 --set fricr=0.01
jaxdem run shpb --scale $scale --out runs/shpb_$scale/wet_S0.2_fricr0.1 --set fricr=0.1 --set saturation=0.2 --set coordination=5.5
