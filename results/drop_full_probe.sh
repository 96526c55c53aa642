#!/bin/bash
# Throughput of the full-scale drop test (28,579 grains of river sand, paper sizes) on this machine:
# a short run of both phases (dry plug settling, then the wet impact with capillary bridges), NOT a
# result: 0.5 ms of settling leaves the loose lattice unsettled, and 0.5 ms of impact is the first
# contact. The full case (`jaxdem run drop --scale full`) needs 0.08 s of settling (9.2e5 steps,
# cached afterwards) and up to 0.3 s after impact (3.45e6 steps) at dt = 8.69e-8 s.
. .venv/bin/activate
out=${1:-runs/drop_full_probe}
/usr/bin/time -v jaxdem run drop --scale full --set prep_time=0.0005 --set max_time=0.0005 \
    --set output_interval=0.00025 --set coordination=5.5 --out "$out" 2>&1 | tr '\r' '\n' | \
    grep -E "particle-steps/s|Maximum resident|Elapsed|pile_height|wall_time" | tail -25
