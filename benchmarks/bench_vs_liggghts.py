"""jaxdem against LIGGGHTS 3.8 on the same settled 32,000-grain column, back to back.

    python benchmarks/bench_vs_liggghts.py [--steps 2000] [--dtype mixed] [--ranks 2] [--no-wet]

1. Installs LIGGGHTS from the distribution if `liggghts` is missing (`apt-get install liggghts
   openmpi-bin`, as root).
2. Makes the column once (cached in $JAXDEM_CACHE/liggghts-column, default ~/.cache/jaxdem):
   the inputs in benchmarks/liggghts/ pour ~32,000 river-sand grains into the 14 mm tube with
   soft contacts, stiffen them and settle the column at the real stiffness with jaxdem's laws
   (about 4 minutes on 2 cores), then dump it (`column_settled.dump`). The state is checked
   against the benchmark's definition of rest: >= 3.5 touching neighbours per grain and
   KE_trans / (N m g d) < 1e-4.
3. Times LIGGGHTS (`timed.in`, `--ranks` MPI ranks, and 1 rank) and jaxdem (the dumped grains
   and velocities, at jaxdem's default time step, which timed.in also uses) back to back.
4. Prints one JSON line per case: both codes' particle-steps/s (medians of `--repeats`
   alternating rounds), the ratio jaxdem / LIGGGHTS at `--ranks` ranks, contacts per grain and kinetic energy at the start and end of each timed
   run, and the machine load. The wet line times jaxdem on the same column with capillary
   bridges on (eq. 11, VOL and contact angle of the paper's defaults, the pair list reaching
   the rupture distance); LIGGGHTS' capillary models (easo/capillary/viscous, needing a liquid
   content per grain) are not jaxdem's law, so that line has no peer figure.

The timed runs start from the dumped state; jaxdem's first `--steps` steps compile and warm up
(its contacts then carry jaxdem's own tangential history) and the next `--steps` are timed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
INPUTS = os.path.join(HERE, "liggghts")
_MPI_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}


def _log(msg: str) -> None:
    sys.stderr.write(f"[bench_vs_liggghts] {msg}\n")
    sys.stderr.flush()


def ensure_liggghts() -> str:
    """Path of the `liggghts` binary, installing Debian's package if it is missing."""
    exe = shutil.which("liggghts")
    if exe:
        return exe
    if os.geteuid() != 0:
        raise SystemExit("liggghts is not installed and this is not root: run 'apt-get install liggghts openmpi-bin'")
    _log("installing LIGGGHTS from the distribution (apt-get install liggghts openmpi-bin)")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    subprocess.run(["apt-get", "update", "-q"], check=True, env=env, stdout=subprocess.DEVNULL)
    subprocess.run(["apt-get", "install", "-y", "-q", "liggghts", "openmpi-bin"], check=True, env=env,
                   stdout=subprocess.DEVNULL)
    exe = shutil.which("liggghts")
    if not exe:
        raise SystemExit("apt-get installed liggghts but it is not on PATH")
    return exe


def _run_liggghts(workdir: str, script: str, ranks: int, *args: str) -> str:
    cmd = ["liggghts", "-in", script, *args]
    if ranks > 1:
        cmd = ["mpirun", "-np", str(ranks), *cmd]
    out = subprocess.run(cmd, cwd=workdir, env={**os.environ, **_MPI_ENV}, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"LIGGGHTS failed ({' '.join(cmd)} in {workdir}):\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}")
    return out.stdout


def make_column(cache: str, ranks: int) -> str:
    """Make (once) and return the folder holding column.settled.restart and column_settled.dump."""
    os.makedirs(cache, exist_ok=True)
    dump = os.path.join(cache, "column_settled.dump")
    if os.path.exists(dump) and os.path.exists(os.path.join(cache, "column.settled.restart")):
        return cache
    for f in os.listdir(INPUTS):
        if f.endswith(".in") or f.endswith(".py"):
            shutil.copy(os.path.join(INPUTS, f), cache)
    for soft, name in ((1, "props.in"), (10, "props_soft10.in"), (100, "props_soft100.in")):
        props = subprocess.run([sys.executable, "params.py", str(soft)], cwd=cache, capture_output=True, text=True,
                               check=True).stdout
        with open(os.path.join(cache, name), "w") as f:
            f.write(props)
    t0 = time.perf_counter()
    for step, (script, args) in enumerate((("column.in", ()), ("stiffen.in", ()),
                                           ("settle.in", ("-var", "ndrag", "6000", "-var", "nfree", "2000")))):
        _log(f"making the column, phase {step + 1} of 3 ({script}); {time.perf_counter() - t0:.0f} s so far")
        _run_liggghts(cache, script, ranks, *args)
    _log(f"column made in {time.perf_counter() - t0:.0f} s")
    return cache


def _thermo_rows(log: str) -> list[list[float]]:
    rows = []
    for line in log.splitlines():
        parts = line.split()
        if len(parts) == 6 and all(re.fullmatch(r"[-+0-9.eE]+", p) for p in parts):
            rows.append([float(p) for p in parts])
    return rows


def time_liggghts(workdir: str, ranks: int, steps: int, dt: float, rest_scale: float) -> dict:
    """Time timed.in on `ranks` ranks; parse its loop time and its first and last thermo rows."""
    log = _run_liggghts(workdir, "timed.in", ranks, "-var", "nsteps", str(steps), "-var", "dt", repr(dt))
    m = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", log)
    if not m:
        raise SystemExit(f"could not read LIGGGHTS' loop time:\n{log[-2000:]}")
    loop, n = float(m.group(1)), int(m.group(4))
    rows = _thermo_rows(log)
    # thermo columns (timed.in): step atoms ke rotational-ke contacts-per-grain top-z
    side = lambda row: {"contacts_per_grain": row[4], "kinetic_energy_J": row[2],
                        "kinetic_energy_over_Nmgd": row[2] / rest_scale}
    return {"particle_steps_per_s": n * steps / loop, "seconds": loop, "ranks": ranks, "particles": n,
            "start": side(rows[0]) if rows else None, "end": side(rows[-1]) if rows else None,
            "load_average_1min_before": None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000, help="timed steps of each code (default 2000)")
    ap.add_argument("--dtype", default="mixed", choices=("float32", "mixed", "float64"), help="jaxdem precision")
    ap.add_argument("--ranks", type=int, default=2, help="LIGGGHTS MPI ranks of the reference figure (default 2)")
    ap.add_argument("--repeats", type=int, default=3, help="alternating rounds of both codes (default 3): "
                    "the figures are the medians (a shared machine varies by tens of %% from run to run)")
    ap.add_argument("--no-wet", action="store_true", help="skip the wet (capillary) line")
    a = ap.parse_args()
    if a.steps < 1 or a.ranks < 1 or a.repeats < 1:
        raise SystemExit("--steps, --ranks and --repeats must be >= 1")

    import jax

    if a.dtype != "float32":
        jax.config.update("jax_enable_x64", True)
    import numpy as np

    from jaxdem import bench
    from jaxdem.simulate import default_time_step
    from jaxdem.params import make_params

    ensure_liggghts()
    cache = os.path.join(os.environ.get("JAXDEM_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "jaxdem")),
                         "liggghts-column")
    work = make_column(cache, a.ranks)
    x, r, v, w = bench.read_liggghts_dump(os.path.join(work, "column_settled.dump"), velocities=True)
    state, config, params = bench.column_state(x, r, dtype=a.dtype, velocity=v, angular_velocity=w)
    at_rest = bench.rest_measures(state, params)
    _log(f"settled column: {len(r)} grains, {at_rest['contacts_per_grain']:.3f} contacts per grain, "
         f"KE/(N m g d) = {at_rest['kinetic_energy_over_Nmgd']:.2e}")
    if not (at_rest["contacts_per_grain"] >= 3.5 and at_rest["kinetic_energy_over_Nmgd"] < 1e-4):
        raise SystemExit(f"the cached column in {work} is not at rest by the benchmark's definition "
                         f"({at_rest}); delete the folder to make it again")
    dt = default_time_step(r, make_params())
    m = float(np.mean(4.0 / 3.0 * np.pi * r**3 * float(params.density)))
    rest_scale = len(r) * m * 9.81 * 2.0 * float(np.mean(r))
    machine = {"machine": platform.processor() or platform.machine(), "cores": os.cpu_count(),
               "liggghts_version": "3.8 (Debian package)"}

    # Back to back, alternating: LIGGGHTS at --ranks, then jaxdem, `--repeats` times; LIGGGHTS on
    # 1 rank once. jaxdem's rounds continue from one state (compiled once).
    peer, mine = [], []
    jstate = state
    for k in range(a.repeats):
        load = os.getloadavg()[0]
        _log(f"round {k + 1}/{a.repeats}: LIGGGHTS, {a.ranks} rank(s), {a.steps} steps")
        res = time_liggghts(work, a.ranks, a.steps, dt, rest_scale)
        res["load_average_1min_before"] = load
        peer.append(res)
        _log(f"round {k + 1}/{a.repeats}: jaxdem ({a.dtype}), {a.steps} warm-up + {a.steps} timed steps"
             if k == 0 else f"round {k + 1}/{a.repeats}: jaxdem ({a.dtype}), {a.steps} steps")
        jstate, res = bench.time_state(jstate, config, params, a.steps, warm=(k == 0))
        mine.append(res)
    one_rank = None
    if a.ranks != 1:
        _log(f"LIGGGHTS, 1 rank, {a.steps} steps")
        one_rank = time_liggghts(work, 1, a.steps, dt, rest_scale)
    med = lambda rows: float(np.median([r["particle_steps_per_s"] for r in rows]))
    line = {"case": "dry settled column", "jaxdem_particle_steps_per_s": med(mine),
            f"liggghts_{a.ranks}_ranks_particle_steps_per_s": med(peer),
            "ratio_jaxdem_over_liggghts": med(mine) / med(peer),
            "ratio_per_round": [m["particle_steps_per_s"] / p["particle_steps_per_s"] for m, p in zip(mine, peer)],
            "liggghts_1_rank_particle_steps_per_s": one_rank["particle_steps_per_s"] if one_rank else med(peer),
            "jaxdem_rounds": mine, "liggghts_rounds": peer, "liggghts_1_rank": one_rank, **machine}
    print(json.dumps(line), flush=True)
    dry = med(mine)

    if not a.no_wet:
        state, config, params = bench.column_state(x, r, dtype=a.dtype, velocity=v, angular_velocity=w, capillary=True)
        _log(f"jaxdem wet ({a.dtype}, capillary range {config.neighbors.interaction_range:.3g} m)")
        _, wet = bench.time_state(state, config, params, a.steps)
        print(json.dumps({"case": "wet settled column (capillary bridges on)",
                          "jaxdem_particle_steps_per_s": wet["particle_steps_per_s"],
                          "ratio_wet_over_dry": wet["particle_steps_per_s"] / dry,
                          "liggghts": "no peer figure: LIGGGHTS 3.8's capillary models are not eq. (11)",
                          "capillary_range_m": config.neighbors.interaction_range, "jaxdem": wet, **machine}),
              flush=True)


if __name__ == "__main__":
    main()
