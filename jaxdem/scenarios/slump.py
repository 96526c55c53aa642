"""Slump test (Flores-Johnson et al. 2016, sections 2.2 and 4.1).

A tube of dry river sand (14 mm x 8 mm at full scale) stands on a steel plate; the sand is
settled, levelled at the fill height, settled again, then the tube is lifted at a constant speed
until it clears the pile, and the run continues until the pile is at rest. Outputs: pile height H
and angle of repose (flank fit of the radial profile, spec PHYSICS 9), the profile and a side view.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from .. import __version__, measure, packing
from .. import checkpoint as _checkpoint
from ..io import TrajectoryWriter, write_summary
from ..neighbors import _pair_key, remap_by_key
from ..simulate import kinetic_energy, resolve_params, run, translational_kinetic_energy
from ..state import State, make_state
from ..walls import make_walls
from ._common import Clock, ScenarioParam, check_resume_meta, make_physics, prepare_out, resolve, side_view_png, split_overrides

PARAMETERS = {
    "tube_diameter": ScenarioParam(7.0e-3, 14.0e-3, "m", "inner diameter of the tube"),
    "fill_height": ScenarioParam(4.0e-3, 8.0e-3, "m", "sand is levelled at this height before the lift"),
    "size_scale": ScenarioParam(2.0, 1.0, "-", "factor on every grain diameter"),
    "n_particles": ScenarioParam(0, 0, "-", "grains poured; 0 = enough for the fill height (+15 %)"),
    "lift_speed": ScenarioParam(0.05, 0.05, "m/s", "constant tube lift speed (the paper gives none)"),
    "prep_time": ScenarioParam(0.04, 0.08, "s", "settling time before levelling"),
    "relax_time": ScenarioParam(0.01, 0.02, "s", "settling time after levelling"),
    "max_time": ScenarioParam(0.2, 0.5, "s", "longest simulated time after the lift starts"),
    "rest_ke_per_grain": ScenarioParam(1e-12, 1e-13, "J", "at rest below this mean translational kinetic energy "
                                       "per grain (a grain spinning in place keeps its rotational energy)"),
    "plate_size": ScenarioParam(0.06, 0.06, "m", "side of the square plate (domain)"),
    "output_interval": ScenarioParam(5.0e-3, 5.0e-3, "s", "simulated time between trajectory frames"),
    "profile_bin": ScenarioParam(0.5e-3, 0.5e-3, "m", "radial bin width of the surface profile"),
    "rolling_constant_torque": ScenarioParam(0, 0, "-", "1 = the constant rolling torque with a no-reversal "
                                             "limiter (Ai et al. 2011 type A, `Config.rolling_law` 'constant') "
                                             "for the whole run (filling, lift, settling); 0 = the "
                                             "elastic-plastic rolling spring (type C, default)"),
}


def _tube_walls(R, length, z0=0.0, v=0.0):
    return make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))],
                      cylinders=[dict(base=(0, 0, z0), axis=(0, 0, 1), radius=R, length=length, velocity=(0, 0, v))])


def keep_subset(state: State, keep, walls, config_kw, params) -> tuple[State, object]:
    """A new state with only the grains in `keep`, carrying positions, velocities and pair history."""
    keep = np.asarray(keep, bool)
    old2new = np.cumsum(keep) - 1
    x = np.asarray(state.position)[keep]
    new, config = make_state(x, np.asarray(state.radius)[keep], velocity=np.asarray(state.velocity)[keep],
                             angular_velocity=np.asarray(state.angular_velocity)[keep], walls=walls, **config_kw)
    N, M = state.n, new.n
    i, j = np.asarray(state.pairs.i), np.asarray(state.pairs.j)
    ok = (i < N) & (j < N)
    ok[ok] = keep[i[ok]] & keep[j[ok]]
    ni = np.where(ok, old2new[np.minimum(i, N - 1)], M)
    nj = np.where(ok, old2new[np.minimum(j, N - 1)], M)
    order = np.argsort(ni.astype(np.int64) * (M + 1) + nj, kind="stable")
    old_key = _pair_key(jnp.asarray(ni[order], jnp.int32), jnp.asarray(nj[order], jnp.int32), M)
    new_key = _pair_key(new.pairs.i, new.pairs.j, M)
    hist = remap_by_key(old_key, new_key, new.pairs.i < M,
                        jax.tree_util.tree_map(lambda h: jnp.asarray(h)[order], state.pair_history))
    return new.replace(pair_history=hist), config


def _inputs(scale, dtype, overrides):
    """(scenario values, Params with dt unresolved) from the overrides, validated eagerly."""
    phys, scen = split_overrides(overrides, PARAMETERS)
    sv = resolve(PARAMETERS, scale, scen)
    params = make_physics(phys, jnp.float32 if dtype == "float32" else jnp.float64)
    if sv["rolling_constant_torque"] not in (0, 1):
        raise ValueError(f"Scenario parameter 'rolling_constant_torque' = {sv['rolling_constant_torque']} [-] "
                         f"must be 0 or 1")
    if not (sv["tube_diameter"] > 0 and sv["fill_height"] > 0 and sv["lift_speed"] > 0):
        raise ValueError(f"Scenario parameters 'tube_diameter', 'fill_height' [m] and 'lift_speed' [m/s] must be > 0, "
                         f"got {sv['tube_diameter']}, {sv['fill_height']}, {sv['lift_speed']}")
    return sv, params


def _state_kw(sv, box_lo, box_hi, dtype):
    return dict(box_lo=tuple(box_lo), box_hi=tuple(box_hi), dtype=dtype,
                rolling_law="constant" if sv["rolling_constant_torque"] else "spring")


def build(scale="small", seed=0, dtype="float32", progress=True, **overrides):
    """Fill, settle, level and re-settle the tube. Returns (state, config, params, scenario values)."""
    return _build(scale, seed, dtype, progress, **overrides)[:4]


# Steps per host chunk of the filling (settle and relax): the filling checkpoint is written after each.
FILL_CHUNK = 5000


def _build(scale="small", seed=0, dtype="float32", progress=True, checkpoint: str | None = None,
           resume: bool = False, **overrides):
    """`build`, and the set-up a resumed run needs to rebuild the same walls and domain:
    {"tube_length": [m], "box_lo": [m], "box_hi": [m]}.

    `checkpoint`: a file that receives the filling's complete state after every chunk (phase
    'settle' or 'relax'); with `resume` and that file present, the filling continues from it (the
    same physics and scenario only, as a lift checkpoint)."""
    sv, params = _inputs(scale, dtype, overrides)
    R, H = 0.5 * sv["tube_diameter"], sv["fill_height"]
    n = sv["n_particles"] or int(1.15 * packing.estimate_count(math.pi * R * R * H, "river_sand", scale=sv["size_scale"]))
    x, r = packing.loose_column(n, R, "river_sand", seed=seed, scale=sv["size_scale"])
    rmax = float(r.max())
    top = float(x[:, 2].max()) + 4 * rmax
    half = 0.5 * sv["plate_size"]
    kw = _state_kw(sv, (-half, -half, -2 * rmax), (half, half, top + H + 4 * rmax), dtype)
    setup = {"tube_length": top, "box_lo": list(kw["box_lo"]), "box_hi": list(kw["box_hi"])}
    state, config = make_state(x, r, walls=_tube_walls(R, top), **kw)
    params = resolve_params(params, r)
    dt = float(params.dt)
    phase = "settle"
    if checkpoint is not None and resume and os.path.exists(checkpoint):
        arrays, saved = _checkpoint.load(checkpoint)
        phase = saved["phase"]
        state, config = _state_from_checkpoint(checkpoint, arrays[0], saved,
                                               _resume_meta(scale, seed, dtype, params, sv), R, top, kw)
        if progress:
            print(f"[slump] filling resumed from {checkpoint}: phase {phase}, step {int(state.step)}, "
                  f"t = {float(state.time):.4g} s", file=sys.stderr)

    def saver(ph):
        if checkpoint is None:
            return None
        meta = {**_resume_meta(scale, seed, dtype, params, sv), "setup": setup, "time_step_s": dt, "phase": ph}
        return lambda s: _checkpoint.save(checkpoint, [s], meta)

    ke = lambda s: float(kinetic_energy(s, params))  # the filling's stop rule: total energy, as before
    rest = sv["rest_ke_per_grain"] * n
    settled = lambda s: ke(s) < rest and float(s.time) > 0.01
    if phase == "settle":
        # Counted from step 0 of the pour, so a resumed settle stops where the uninterrupted one
        # would (also when the crash came after the stop rule held but before the levelling).
        n_settle = max(0, int(sv["prep_time"] / dt) - int(state.step))
        if int(state.step) > 0 and settled(state):
            n_settle = 0
        state, config, _ = run(state, params, config, n_settle, chunk=FILL_CHUNK, progress=progress,
                               label="slump: settle", on_chunk=saver("settle"), stop_when=settled)
        xs, rs = np.asarray(state.position), np.asarray(state.radius)
        keep = (xs[:, 2] + rs <= H) & np.asarray(state.active)
        if keep.sum() < 10:
            raise ValueError(f"Only {int(keep.sum())} grains below fill_height = {H} m: pour more (n_particles)")
        # The levelled column starts a new clock (step 0): the relax is counted from there.
        state, config = keep_subset(state, keep, _tube_walls(R, top), kw, params)
    n_relax = max(0, int(sv["relax_time"] / dt) - int(state.step))
    state, config, _ = run(state, params, config, n_relax, chunk=FILL_CHUNK, progress=progress,
                           label="slump: relax", on_chunk=saver("relax"))
    return state, config, params, sv, setup


# Stopping rules: a resumed run may change them, not the physics or the set-up.
_RESUME_MAY_CHANGE = ("max_time", "rest_ke_per_grain")


def _resume_meta(scale, seed, dtype, params, sv) -> dict:
    """What a checkpoint must share with the call that resumes it (JSON-normalised)."""
    return json.loads(json.dumps({"scale": scale, "seed": seed, "dtype": dtype, "params": params.to_dict(),
                                  "scenario": {k: v for k, v in sv.items() if k not in _RESUME_MAY_CHANGE}},
                                 default=str))


def _restore(path, scale, seed, dtype, overrides):
    """(state, config, params, sv, setup, lift start {"time", "step"}) from the checkpoint `path` of
    this same run; refuses another physics or scenario (`ValueError` naming the field)."""
    sv, params = _inputs(scale, dtype, overrides)
    arrays, saved = _checkpoint.load(path)
    a, setup, start = arrays[0], saved["setup"], saved["lift_start"]
    params = resolve_params(params.replace(dt=jnp.asarray(saved["time_step_s"], params.dt.dtype)), a["radius"])
    state, config = _state_from_checkpoint(path, a, saved, _resume_meta(scale, seed, dtype, params, sv),
                                           0.5 * sv["tube_diameter"], setup["tube_length"],
                                           _state_kw(sv, setup["box_lo"], setup["box_hi"], dtype))
    return state, config, params, sv, setup, start


def _state_from_checkpoint(path, a, saved, expected, tube_radius, tube_length, kw):
    """(state, config) saved in the checkpoint `path` (its arrays `a`, its meta `saved`), if that
    meta agrees with `expected` (`_resume_meta` of the resuming call; else `ValueError` naming the
    field). `tube_radius`, `tube_length` [m] and the `_state_kw` `kw` rebuild the same walls and domain."""
    check_resume_meta({k: saved.get(k) for k in ("scale", "seed", "dtype", "params", "scenario")},
                      expected, PARAMETERS, _RESUME_MAY_CHANGE, path)
    # The template only fixes shapes, walls and history fields (after the levelling: fewer grains);
    # every value comes from the checkpoint, so the wall-overlap check of fresh input does not apply
    # (the tube may have moved).
    template, config = make_state(a["position"], a["radius"], walls=_tube_walls(tube_radius, tube_length),
                                  wall_overlap_tolerance=math.inf, **kw)
    return _checkpoint.restore_state(template, a, config)


def run_slump(out: str, scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True,
              resume: bool = False, **overrides) -> dict:
    """Run the slump test and write the output contract into `out`. Returns the summary dict.

    From the lift on, `out/checkpoint.npz` holds the complete state at every trajectory frame
    (written atomically); before it, during the filling, `out/filling_checkpoint.npz` holds it
    after every chunk of `FILL_CHUNK` steps (removed once the lift's first frame is written).
    `resume=True` continues the run in `out` from the lift checkpoint, or else from the filling
    one: the same call, with a larger `max_time` or another `rest_ke_per_grain` if wanted (any
    other change of physics or scenario is refused, naming the field); the trajectory is continued
    in place. A fresh run (`resume=False`) removes both checkpoints of an earlier run in `out`."""
    clock = Clock()
    ckpt_path = os.path.join(out, "checkpoint.npz")
    fill_path = os.path.join(out, "filling_checkpoint.npz")
    if resume and not (os.path.exists(ckpt_path) or os.path.exists(fill_path)):
        raise ValueError(f"Run field 'resume' = True but there is no checkpoint {ckpt_path} (lift) or {fill_path} "
                         f"(filling)")
    if resume and os.path.exists(ckpt_path):
        state, config, params, sv, setup, start = _restore(ckpt_path, scale, seed, dtype, overrides)
        t_start, step_start, t_resume = start["time"], start["step"], float(state.time)
    else:
        # Validate before touching `out`; then the filling checkpoints itself (a long filling at
        # the paper's E is not lost to a crash) and a fresh run never reads a stale one.
        _inputs(scale, dtype, overrides)
        prepare_out(out)
        for stale in ((ckpt_path, fill_path) if not resume else ()):
            if os.path.exists(stale):
                os.remove(stale)
        state, config, params, sv, setup = _build(scale, seed, dtype, progress, checkpoint=fill_path, resume=resume,
                                                  **overrides)
        walls = state.walls
        # Start the lift: the tube gets its constant upward velocity.
        state = state.replace(walls=dataclasses.replace(
            walls, cyl_velocity=jnp.zeros_like(walls.cyl_velocity).at[:, 2].set(sv["lift_speed"])))
        t_start, step_start, t_resume = float(state.time), int(state.step), None
    prepare_out(out)
    H = sv["fill_height"]
    dt = float(params.dt)
    n = state.n
    meta = {**_resume_meta(scale, seed, dtype, params, sv), "setup": setup, "time_step_s": dt,
            "lift_start": {"time": t_start, "step": step_start}}
    ke_fn = lambda s: kinetic_energy(s, params)
    # At rest on the translational energy: a grain spinning in place about its contact normal
    # keeps rotational energy forever (see translational_kinetic_energy).
    rest_fn = lambda s: float(translational_kinetic_energy(s, params))
    rest = sv["rest_ke_per_grain"] * n
    t_clear = (H + 2 * float(jnp.max(state.radius))) / sv["lift_speed"]
    chunk = max(1, int(round(sv["output_interval"] / dt)))
    # Counted in steps since the lift started (a float32 clock drifts over 1e6 steps).
    n_steps = max(0, int(math.ceil(sv["max_time"] / dt)) - (int(state.step) - step_start))
    done = lambda s: float(s.time) - t_start > t_clear and rest_fn(s) < rest
    if t_resume is not None and done(state):
        n_steps = 0  # a run that ended at rest is not stepped again (only re-measured)

    def frame(s, w):
        w.append(s)
        _checkpoint.save(ckpt_path, [s], meta)
        if os.path.exists(fill_path):  # the lift's checkpoint supersedes the filling's
            os.remove(fill_path)

    with TrajectoryWriter(os.path.join(out, "trajectory.h5"), config, params, ke_fn,
                          extra_attrs={"scenario": "slump", "scenario_parameters": sv}, append_after=t_resume) as w:
        if t_resume is None:
            frame(state, w)
        state, config, info = run(state, params, config, n_steps, chunk=chunk,
                                  on_chunk=lambda s: frame(s, w), progress=progress, label=f"slump {scale}",
                                  stop_when=done)
    x, r, act = np.asarray(state.position), np.asarray(state.radius), np.asarray(state.active)
    c, h = measure.radial_profile(x, r, act, bin_width=sv["profile_bin"])
    angle, window = measure.angle_of_repose(c, h)
    angle_mono, window_mono = measure.angle_of_repose(c, h, min_height=monolayer_height(r))
    H_pile = measure.pile_height(x, r, act, centre_radius=max(1.0e-3, 2 * float(r.max())))
    v_fill = math.pi * (0.5 * sv["tube_diameter"]) ** 2 * sv["fill_height"]
    summary = {
        "scenario": "slump", "scale": scale, "seed": seed, "jaxdem_version": __version__, "dtype": dtype,
        "particle_count": n, "time_step_s": dt, "steps": int(state.step) - step_start,
        "simulated_time_s": float(state.time) - t_start, "resumed_from_time_s": None if t_resume is None else t_resume - t_start,
        "parameters": params.to_dict(), "scenario_parameters": sv,
        "pile_height_mm": H_pile * 1e3, "angle_of_repose_deg": angle,
        "flank_window_mm": [window[0] * 1e3, window[1] * 1e3],
        # The same fit without the one-grain apron of a spread pile (a diagnostic; see monolayer_height).
        "angle_above_monolayer_deg": angle_mono,
        "flank_window_above_monolayer_mm": [window_mono[0] * 1e3, window_mono[1] * 1e3],
        # The flank a cone of this H holding the tube's fill volume would have: an angle close to it
        # says the pile is a cone, whose H already fixes the angle (measure.equal_volume_cone_angle).
        "fill_volume_cone_angle_deg": measure.equal_volume_cone_angle(H_pile, v_fill),
        # Base, base angle and profile exponent: diagnostics; the angle of repose stays the flank fit.
        **shape_diagnostics(x, r, act, H_pile, sv),
        "radial_profile_mm": {"r": (c * 1e3).tolist(), "height": [None if not np.isfinite(v) else v * 1e3 for v in h]},
        "kinetic_energy_J": float(ke_fn(state)), "translational_kinetic_energy_J": rest_fn(state),
        "at_rest": bool(rest_fn(state) < rest),
        # A softened grain (youngs_modulus) is a fair stand-in only while the overlaps stay small.
        "max_overlap_over_smaller_radius": max_overlap_ratio(state),
        "tube_cleared": bool(float(state.time) - t_start > t_clear), "lost_particles": info["lost_particles"],
        "target": {"pile_height_mm": 7.0, "angle_of_repose_deg": 21.3, "angle_sd_deg": 0.9},
        "ls_dyna": {"pile_height_mm": 7.2, "angle_of_repose_deg": 23.1},
        "wall_time_s": clock.elapsed(), "particle_steps_per_s": info["particle_steps_per_s"],
    }
    side_view_png(os.path.join(out, "side_view.png"), x, r, act,
                  title=f"slump: H = {H_pile * 1e3:.2f} mm, angle = {angle:.1f} deg")
    _profile_png(os.path.join(out, "profile.png"), c, h, window, angle)
    write_summary(os.path.join(out, "summary.json"), summary)
    return summary


def _profile_png(path, c, h, window, angle):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3), dpi=120)
    ax.plot(np.asarray(c) * 1e3, np.asarray(h) * 1e3, "o-", ms=3)
    ax.axvspan(window[0] * 1e3, window[1] * 1e3, alpha=0.2, label=f"flank fit: {angle:.1f} deg")
    ax.set_xlabel("radius [mm]"); ax.set_ylabel("surface height [mm]"); ax.legend()
    fig.tight_layout(); fig.savefig(path); plt.close(fig)


# ----------------------------------------------------------------------------------------------
# Calibration support: prepare the levelled columns once per seed, then lift with given Params.
# ----------------------------------------------------------------------------------------------

# The reduced "calibration" scale used on a 2-core CPU (documented in calibration/README.md).
# Geometry: the paper's tube and fill halved (14 x 8 mm -> 7 x 4 mm, aspect kept), grains twice
# the paper's diameters (size_scale 2: tube/grain diameter ratio 10 instead of 41). Grains 1000x
# softer (E = 70 MPa: dt ~ E^-1/2 is 32x longer; the resting overlaps stay < 0.5 % of a radius,
# measured overlaps are reported by `lift`). Lift at 0.1 m/s instead of 0.05 m/s and settle
# 80 ms after the tube has cleared the pile (a static step count, needed for the rollout). 80 ms,
# not the 20 ms of the first ten sessions: at fricr 0.1 the 4-seed pile still creeps after
# 20 ms (H 2.59 -> 1.98 -> 1.95 mm, angle 17.6 -> 7.5 -> 6.7 deg at 20 / 80 / 160 ms; largest
# member KE 2.1e-7 / 1.6e-8 / 9.8e-10 J), while at (0.5, 0.65) H holds (3.42 / 3.39 / 3.39 mm;
# calibration/results/settle_time_probe.json).
CALIBRATION_SCALE = {
    "tube_diameter": 7.0e-3, "fill_height": 4.0e-3, "size_scale": 2.0, "lift_speed": 0.1,
    "prep_time": 0.03, "relax_time": 0.005, "youngs_modulus": 70e6,
}
CALIBRATION_SETTLE_S = 0.08  # simulated time after the tube clears the pile [s]


class NeighbourOverflow(RuntimeError):
    """A lift overflowed the shared neighbour capacity (caller grows and re-runs from the start)."""


@dataclasses.dataclass
class PreparedSlump:
    """Levelled columns, one per seed, padded to one particle count and one static `Config`.

    Attributes:
      states: Batched `State` (leading member axis), the tube already moving up at `lift_speed`.
      config: Shared static config (capacities harmonised over the members).
      params: Base `Params` (dt resolved) used to prepare the columns.
      sv: Scenario values. seeds: the seeds. n_grains: real grains per member (the rest are
        inactive ghost grains parked at the plate's edge, outside every measurement).
      n_steps: Static number of lift + settle steps. t_clear: time for the tube to clear [s].
      settle_s: simulated time after clearing [s].
    """

    states: State
    config: object
    params: object
    sv: dict
    seeds: tuple
    n_grains: tuple
    n_steps: int
    t_clear: float
    settle_s: float

    def member(self, k: int) -> State:
        return jax.tree_util.tree_map(lambda a: a[k], self.states)

    @property
    def n_members(self) -> int:
        return len(self.seeds)

    def grow(self, factor: float = 1.5) -> None:
        """Enlarge the shared capacities (after an overflow), histories carried."""
        from ..batch import grow_batched

        self.states, self.config = grow_batched(self.states, self.config, factor)

    def with_lift(self, lift_speed: float | None = None, settle_s: float | None = None) -> "PreparedSlump":
        """The same levelled columns lifted at another speed and/or settled for another time.

        Args:
          lift_speed: Tube lift speed [m/s], > 0 (default: unchanged).
          settle_s: Simulated time after the tube has cleared the pile [s], >= 0 (default: unchanged).
        Returns a new `PreparedSlump` (states shared, tube velocity, `n_steps`, `t_clear` and
        `sv["lift_speed"]` updated); the columns are not re-prepared, so every lift speed starts
        from the same grains (common random numbers across speeds).
        """
        v = float(self.sv["lift_speed"] if lift_speed is None else lift_speed)
        settle = float(self.settle_s if settle_s is None else settle_s)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"lift_speed = {lift_speed} [m/s] must be > 0")
        if not (math.isfinite(settle) and settle >= 0):
            raise ValueError(f"settle_s = {settle_s} [s] must be >= 0")
        w = self.states.walls
        states = self.states.replace(walls=dataclasses.replace(w, cyl_velocity=w.cyl_velocity.at[..., 2].set(v)))
        t_clear, n_steps = _lift_schedule(self.sv["fill_height"], float(np.max(np.asarray(self.states.radius))), v,
                                          settle, float(self.params.dt))
        return dataclasses.replace(self, states=states, sv={**self.sv, "lift_speed": v}, n_steps=n_steps,
                                   t_clear=t_clear, settle_s=settle)

    def describe(self) -> dict:
        return {"seeds": list(self.seeds), "grains_per_seed": list(self.n_grains), "n_steps_lift": self.n_steps,
                "time_step_s": float(self.params.dt), "lift_time_s": self.n_steps * float(self.params.dt),
                "t_clear_s": self.t_clear, "settle_after_clear_s": self.settle_s,
                "scenario_parameters": self.sv, "base_parameters": self.params.to_dict()}


def _lift_schedule(fill_height: float, rmax: float, lift_speed: float, settle_s: float, dt: float):
    """(time for the tube's rim to clear the fill plus a grain diameter [s], static lift + settle step count)."""
    t_clear = (fill_height + 2 * rmax) / lift_speed
    return t_clear, int(math.ceil((t_clear + settle_s) / dt))


def _pad_state(state: State, n_pad: int, walls, kw) -> State:
    """`state` with inactive ghost grains appended up to `n_pad`, pair and wall history carried."""
    from ..neighbors import _wall_key

    N = state.n
    extra = n_pad - N
    x, r = np.asarray(state.position), np.asarray(state.radius)
    if extra < 0:
        raise ValueError(f"n_pad = {n_pad} is below the particle count {N}")
    lo, hi = np.asarray(kw["box_lo"]), np.asarray(kw["box_hi"])
    rmax = float(r.max())
    step = 3.0 * rmax
    # Ghosts: a row along each side of the plate, clear of each other and of every real grain.
    along = np.arange(lo[1] + 2 * rmax, hi[1] - 2 * rmax, step)
    slots = [(xx, yy) for xx in (hi[0] - 2 * rmax, lo[0] + 2 * rmax) for yy in along]
    if extra > len(slots):
        raise ValueError(f"Cannot park {extra} ghost grains on the plate's edge ({len(slots)} slots)")
    zg = 0.5 * (lo[2] + hi[2])
    g = np.array([[a, b, zg] for a, b in slots[:extra]]).reshape(-1, 3)
    xp = np.concatenate([x, g])
    rp = np.concatenate([r, np.full(extra, r.min())])
    z3 = np.zeros((extra, 3))
    new, config = make_state(xp, rp, velocity=np.concatenate([np.asarray(state.velocity), z3]),
                             angular_velocity=np.concatenate([np.asarray(state.angular_velocity), z3]),
                             walls=walls, **kw)
    M = n_pad
    i, j = np.asarray(state.pairs.i), np.asarray(state.pairs.j)
    ok = i < N
    oi = jnp.asarray(np.where(ok, i, M), jnp.int32)
    oj = jnp.asarray(np.where(ok, j, M), jnp.int32)
    hist = remap_by_key(_pair_key(oi, oj, M), _pair_key(new.pairs.i, new.pairs.j, M), new.pairs.i < M,
                        state.pair_history)
    W = sum(walls.counts)
    wp = np.asarray(state.pairs.wall_p)
    owp = jnp.asarray(np.where(wp < N, wp, M), jnp.int32)
    whist = remap_by_key(_wall_key(owp, state.pairs.wall_w, W), _wall_key(new.pairs.wall_p, new.pairs.wall_w, W),
                         new.pairs.wall_p < M, state.wall_history)
    active = jnp.asarray(np.arange(M) < N)
    return new.replace(pair_history=hist, wall_history=whist, active=active, time=state.time), config


def _harmonise(states, config, factor: float):
    """Members rebuilt into one shared spec (largest capacities x `factor`), see `batch.harmonise`."""
    from ..batch import harmonise

    return harmonise(states, config, factor, 1.0)


def prepare_columns(seeds=(0, 1, 2, 3), scale: str = "small", dtype: str = "float64", progress: bool = False,
                    settle_s: float = CALIBRATION_SETTLE_S, headroom: float = 1.3, n_pad: int | None = None,
                    **overrides) -> PreparedSlump:
    """Fill, settle and level one column per seed ONCE (common random numbers for every later
    parameter value), pad them to one particle count, harmonise their neighbour capacities and
    start the tube moving. `overrides` as for `build` (physical values here only shape the
    preparation; the lift takes its own `Params`). Use `**CALIBRATION_SCALE` for the reduced
    calibration scale."""
    from ..batch import stack

    built = []
    for s in seeds:
        built.append(build(scale, int(s), dtype, progress, **overrides))
    sv = built[0][3]
    params = built[0][2]
    n_real = [b[0].n for b in built]
    M = n_pad or max(n_real)
    # One domain (member 0's box; every member's grains lie well inside it) and one static config.
    box = dict(box_lo=built[0][1].neighbors.box_lo, box_hi=built[0][1].neighbors.box_hi, dtype=dtype,
               rolling_law=built[0][1].rolling_law)
    states, configs = [], []
    for st, _, _, _ in built:
        ps, cf = _pad_state(st, M, st.walls, box)
        w = ps.walls
        ps = ps.replace(walls=dataclasses.replace(
            w, cyl_velocity=jnp.zeros_like(w.cyl_velocity).at[:, 2].set(sv["lift_speed"])))
        states.append(ps)
        configs.append(cf)
    states, config = _harmonise(states, configs[0], headroom)
    batch = stack(states)
    rmax = float(np.max(np.asarray(states[0].radius)))
    t_clear, n_steps = _lift_schedule(sv["fill_height"], rmax, sv["lift_speed"], settle_s, float(params.dt))
    return PreparedSlump(states=batch, config=config, params=params, sv=sv, seeds=tuple(int(s) for s in seeds),
                         n_grains=tuple(n_real), n_steps=n_steps, t_clear=t_clear, settle_s=settle_s)


def soft_pile_height(position, radius, active, centre_radius: float, temperature: float, edge_softness: float):
    """Differentiable pile height [m] (jax): a softmax-weighted mean of the grain tops within a soft
    central disc (weights m_i exp(top_i / T), m_i = sigmoid((centre_radius - rho_i) / edge)).
    With T about a grain radius it averages the few highest central tops, like `measure.pile_height`
    (mean of the top 5); its bias against the hard value is reported by the calibration driver."""
    x = jnp.asarray(position)
    rho = jnp.sqrt(x[:, 0] ** 2 + x[:, 1] ** 2 + 1e-30)
    top = x[:, 2] + jnp.asarray(radius)
    logm = jax.nn.log_sigmoid((centre_radius - rho) / edge_softness) + jnp.where(active, 0.0, -1e4)
    logw = logm + top / temperature
    w = jax.nn.softmax(logw)
    return jnp.sum(w * top)


def centre_radius(sv: dict) -> float:
    """Radius of the central disc of the pile-height measurement [m] (as in `run_slump`)."""
    from ..packing import SIZE_DISTRIBUTIONS

    rmax = 0.5 * float(SIZE_DISTRIBUTIONS["river_sand"][0].max()) * sv["size_scale"]
    return max(1.0e-3, 2 * rmax)


def monolayer_height(radius) -> float:
    """Lowest surface height [m] that is more than one grain thick: 1.25 x the largest grain
    diameter (a monolayer's tops lie at most one diameter up; a quarter grain of margin). Used as
    `measure.angle_of_repose(min_height=...)` to fit the flank above a spread pile's apron."""
    return 1.25 * 2.0 * float(np.max(np.asarray(radius)))


def measure_soft(state: State, sv: dict, n_bins: int = 40):
    """(H [mm], angle [deg]) of a pile, differentiable (jax; ghost grains excluded).

    H: `soft_pile_height` in the disc of `centre_radius(sv)`, temperature 0.1 mm x size_scale.
    Angle: `measure.soft_radial_profile` (bins of `profile_bin`, T = 0.02 mm, edges 0.01 mm) and
    `measure.soft_angle_of_repose` (flank between 0.2 and 0.8 of the top). Ghost grains sit far
    outside the profile's bins (at the plate's edge) and are masked out of H.
    """
    r = state.radius
    H = soft_pile_height(state.position, r, state.active, centre_radius=centre_radius(sv),
                         temperature=0.1e-3 * sv["size_scale"], edge_softness=1e-5)
    c, h, mass = measure.soft_radial_profile(state.position, r, sv["profile_bin"], n_bins, 2e-5, 1e-5)
    angle = measure.soft_angle_of_repose(c, h, mass)
    return jnp.stack([H * 1e3, angle])


def measure_hard(state: State, sv: dict) -> dict:
    """Hard estimators (measure.radial_profile / angle_of_repose / pile_height) on the host."""
    act = np.asarray(state.active)
    x, r = np.asarray(state.position), np.asarray(state.radius)
    c, h = measure.radial_profile(x, r, act, bin_width=sv["profile_bin"])
    angle, window = measure.angle_of_repose(c, h)
    H = measure.pile_height(x, r, act, centre_radius=max(1.0e-3, 2 * float(r.max())))
    return {"pile_height_mm": H * 1e3, "angle_of_repose_deg": angle, "flank_window_mm": [window[0] * 1e3, window[1] * 1e3],
            **shape_diagnostics(x, r, act, H, sv)}


def shape_diagnostics(x, r, act, H: float, sv: dict) -> dict:
    """The base holding 99 % of the grain volume [mm], the angle atan(H / R) a reading from the
    pile's height and base would give [deg], and the exponent n [-] of the profile H (1 - r/R)^n
    holding the tube's fill (1: a cone; > 1: concave). Diagnostics beside the spec's flank fit
    (PHYSICS 9); calibration/README.md, "The base angle". `H` [m]."""
    R_foot = measure.footprint_radius(x, r, act, fraction=0.99)
    v_fill = math.pi * (0.5 * sv["tube_diameter"]) ** 2 * sv["fill_height"]
    return {"footprint_radius_mm": R_foot * 1e3,
            "base_angle_deg": math.degrees(math.atan2(H, R_foot)) if R_foot > 0 else float("nan"),
            "profile_exponent": float(measure.profile_exponent(H, R_foot, v_fill))}


def lift(prepared: PreparedSlump, params, k: int, n_steps: int | None = None) -> State:
    """Lift + collapse + settle of member k with `params` (primal; one compilation for all members
    and parameter values). Raises NeighbourOverflow if the shared capacity overflowed."""
    from ..simulate import advance

    s = advance(prepared.member(k), params, prepared.config, jnp.asarray(n_steps or prepared.n_steps, jnp.int32))
    bits = int(s.status)
    if bits & 1:
        raise NeighbourOverflow(f"member {k}: neighbour overflow during the lift")
    if bits & 2:
        from ..simulate import SimulationError
        raise SimulationError(f"member {k}: non-finite state during the lift")
    return s


def max_overlap_ratio(state: State) -> float:
    """Largest grain-grain overlap over the smaller radius [-] of the active grains, read over the
    state's pair list (`measure.max_overlap_ratio`; O(pairs), usable at full scale)."""
    return measure.max_overlap_ratio(state.position, state.radius, state.pairs.i, state.pairs.j, state.active)


class SlumpEnsemble:
    """The slump as a calibration model (see `jaxdem.calibrate`): theta -> per-seed (H [mm], angle
    [deg]) from the differentiable estimators after the lift, for the prepared members.

    `names`: the calibrated Params fields (default fricr, fricd); `fixed`: other Params values.
    Counts every lift in `simulations`; keeps the hard estimators of the last evaluation in
    `last_hard`. Overflow: grows the shared capacity and re-runs the member from its start.
    """

    def __init__(self, prepared: PreparedSlump, names=("fricr", "fricd"), fixed: dict | None = None,
                 progress: bool = False):
        self.prepared = prepared
        self.names = tuple(names)
        self.fixed = dict(fixed or {})
        self.progress = progress
        self.simulations = 0
        self.last_hard = []
        self.last_states = []
        self.observe = functools.partial(measure_soft, sv=_Frozen(prepared.sv))

    @property
    def n_members(self) -> int:
        return self.prepared.n_members

    def params_for(self, theta):
        vals = {k: float(v) for k, v in zip(self.names, np.asarray(theta, float))}
        return self.prepared.params.replace(**{**self.fixed, **vals})

    def _member(self, theta, k):
        while True:
            try:
                return lift(self.prepared, self.params_for(theta), k)
            except NeighbourOverflow:
                self.prepared.grow(1.5)

    def evaluate(self, theta, chunk: int | None = None) -> np.ndarray:
        """Per-member soft outputs (M, K) at the end of the lift. With `chunk`, the lift runs in
        chunks and `self.last_horizon_outputs` (M, chunks, K) keeps the outputs after each."""
        from ..simulate import advance

        ys, self.last_hard, self.last_states, self.last_horizon_outputs = [], [], [], []
        for k in range(self.n_members):
            if chunk:
                while True:
                    s, hz, done, p = self.prepared.member(k), [], 0, self.params_for(theta)
                    while done < self.prepared.n_steps:
                        n = min(chunk, self.prepared.n_steps - done)
                        s = advance(s, p, self.prepared.config, jnp.asarray(n, jnp.int32))
                        done += n
                        hz.append(np.asarray(self.observe(s)))
                    if int(s.status) & 1:
                        self.prepared.grow(1.5)
                        continue
                    break
                self.last_horizon_outputs.append(hz)
            else:
                s = self._member(theta, k)
            self.simulations += 1
            ys.append(np.asarray(self.observe(s)))
            self.last_hard.append(measure_hard(s, self.prepared.sv))
            self.last_states.append(s)
        if chunk:
            self.last_horizon_outputs = np.asarray(self.last_horizon_outputs)
        return np.stack(ys)

    def evaluate_jvp(self, theta, chunk: int | None = None, members=None):
        """Per-member outputs (M, K) and forward-mode derivatives (M, K, P) at the end of the lift.
        With `chunk`, `self.last_horizons` keeps [(steps, y, dy)] of every member after each chunk."""
        from ..calibrate import Overflow, jvp_run

        ys, dys, self.last_horizons = [], [], []
        dirs = [{k: 1.0} for k in self.names]
        for k in (range(self.n_members) if members is None else members):
            while True:
                try:
                    hist = jvp_run(self.prepared.member(k), self.params_for(theta), self.prepared.config,
                                   self.prepared.n_steps, dirs, self.observe, chunk=chunk)
                    break
                except Overflow:
                    self.prepared.grow(1.5)
            self.simulations += 1
            self.last_horizons.append(hist)
            ys.append(hist[-1][1])
            dys.append(hist[-1][2])
        return np.stack(ys), np.stack(dys)


class _Frozen(dict):
    """A hashable read-only dict (scenario values passed to a static jit argument)."""

    def __hash__(self):
        return hash(tuple(sorted((k, v if not isinstance(v, list) else tuple(v)) for k, v in self.items())))

    def __setitem__(self, *a):
        raise TypeError("frozen")


def full_scale_estimate(ms_per_step: float | None = None, particles: int = 32000, dtype: str = "float64",
                        lift_speed: float = 0.05, settle_s: float = 0.1, measure_steps: int = 0) -> dict:
    """Estimate of one full-scale slump on this machine: steps of the lift + settle at the paper's
    grain size and stiffness (dt from eq. (5) with TSSFAC 0.1) times the measured ms/step of a
    `particles`-grain column (measured here with `measure_steps` > 0 via `jaxdem.bench`)."""
    from ..params import make_params
    from ..simulate import default_time_step

    r = packing.sample_radii(1000, "river_sand", 0)
    dt = default_time_step(r, make_params())
    t = (8.0e-3 + 0.46e-3) / lift_speed + settle_s
    out = {"particles": particles, "time_step_s": dt, "simulated_time_s": t, "steps": int(math.ceil(t / dt)),
           "assumptions": f"full scale, E = 70 GPa, lift {lift_speed} m/s until clear + {settle_s} s settle"}
    if measure_steps:
        from ..bench import bench_main

        b = bench_main(particles, measure_steps, dtype)
        ms_per_step = 1e3 * particles / b["particle_steps_per_s"]
        out["bench"] = b
    if ms_per_step:
        out["ms_per_step"] = ms_per_step
        out["wall_time_estimate_s"] = ms_per_step * 1e-3 * out["steps"]
        out["wall_time_estimate_h"] = out["wall_time_estimate_s"] / 3600.0
    return out


CALIBRATION_BOUNDS = {"fricr": (0.005, 1.0), "fricd": (0.01, 1.5)}


def calibration_target(sv: dict) -> tuple[dict, dict]:
    """(target, sigma) of the fit at the scale of `sv`: H = 7.0/8.0 of the fill height (the paper's
    7.0 mm of an 8 mm fill, scaled with the fill), angle 21.3 +- 0.9 deg kept; sigma_H = the
    angle's relative uncertainty (0.9/21.3 = 4.2 %) applied to H (the paper gives none for H)."""
    H = 7.0 / 8.0 * sv["fill_height"] * 1e3
    return {"H_mm": H, "angle_deg": 21.3}, {"H_mm": 0.9 / 21.3 * H, "angle_deg": 0.9}


def calibrate_slump(out: str, init: dict | None = None, seeds=(0, 1, 2, 3), max_iter: int = 8, fd_rel: float = 0.25,
                    scale: str = "calibration", progress: bool = True, **overrides) -> dict:
    """Fit (fricr, fricd) to the slump target with optax (CRN central FD of the ensemble mean,
    adam on the logit box, lr 0.5 x 0.9^k, fitted = mean of the last half of the iterates); writes
    `out/summary.json` after every iteration.

    scale 'calibration' = `CALIBRATION_SCALE` (2-core CPU), 'small'/'full' = the scenario's own
    sizes (full: GPU work). `overrides`: scenario or physical values, as for `build`.
    """
    import optax

    from .. import calibrate as cal

    kw = dict(CALIBRATION_SCALE) if scale == "calibration" else {}
    kw.update(overrides)
    prep = prepare_columns(seeds=seeds, scale="small" if scale == "calibration" else scale, progress=progress, **kw)
    model = SlumpEnsemble(prep)
    target, sigma = calibration_target(prep.sv)
    sched = optax.exponential_decay(0.5, transition_steps=1, decay_rate=0.9)
    prepare_out(out)
    return cal.calibrate(model, target, sigma, init or {"fricr": 0.1, "fricd": 0.3}, CALIBRATION_BOUNDS,
                         method="crn_fd", fd_steps={"fricr": fd_rel, "fricd": fd_rel}, learning_rate=sched,
                         optimizer=optax.adam(sched), max_iter=max_iter, loss_tol=0.25,
                         out=os.path.join(out, "summary.json"), progress=progress,
                         extra={"scale": {"name": scale, **prep.describe()}, "seeds": list(seeds)})
