"""The experiment runner: what every scenario shares, written once.

A scenario (`jaxdem.scenarios.*`) is a declaration: its `FIELDS` (name, default per scale, unit,
allowed range), how it builds its specimen, its phases and its observations. This module owns
the rest:

* `Field` and `resolve_inputs`: `--set` values split into physics (`Params`) and scenario fields,
  typed and range-checked before any work, every error naming the field, its value and unit.
* `Run`: one run's output folder, clock, resume metadata and checkpoint (the complete state of
  every member, contact history keyed by contact, written atomically; `jaxdem.checkpoint`).
* `Phase` and `Run.phases`: a sequence of stepping phases (a duration or a step count, a stop
  rule, a change of the set-up at its start: wall motion, removed grains), each stepped by
  `jaxdem.loop.run_chunks` (overflow regrow, progress), checkpointed after every chunk and
  resumed where it stopped.
* `figure`: matplotlib without a display.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
import time
from typing import Any, Callable

import numpy as np

from . import checkpoint as _checkpoint
from .params import PARAM_UNITS, make_params

__all__ = ["Field", "positive", "nonnegative", "switch", "parse_sets", "resolve_inputs", "Run", "Phase", "cache_path",
           "cached", "cache_root", "cache_entries", "Trajectories", "RUN_FILES", "estimate_memory", "check_memory", "figure", "side_view_png", "top_view_png"]


@dataclasses.dataclass(frozen=True)
class Field:
    """A scenario field: its default at each scale, unit, description and allowed values.

    Attributes:
      small, full: Default at the small and full scale (its type is the field's type).
      unit: SI unit, "-" if dimensionless. help: One line for `jaxdem run --help`.
      lo, hi: Bounds (None: open); `lo_open`/`hi_open` exclude the bound itself.
      choices: Allowed values (for a switch or a name).
    """

    small: Any
    full: Any
    unit: str
    help: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple | None = None

    def default(self, scale: str):
        return self.small if scale == "small" else self.full

    def cast(self, name: str, value, scale: str):
        """`value` as this field's type, checked against its bounds (`ValueError` naming the field)."""
        d = self.default(scale)
        bad = f"Scenario field '{name}' = {value!r} [{self.unit}]"
        try:
            if isinstance(d, bool):
                v = str(value).strip().lower() in ("1", "true", "yes") if isinstance(value, str) else bool(value)
            elif isinstance(d, int):
                f = float(value)
                if not f.is_integer():
                    raise ValueError
                v = int(f)
            elif isinstance(d, float):
                v = float(value)
            else:
                v = type(d)(value)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{bad} is not {'an integer' if isinstance(d, int) and not isinstance(d, bool) else 'a valid ' + type(d).__name__}") from None
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{bad} must be finite")
        if self.choices is not None and v not in self.choices:
            raise ValueError(f"{bad} must be one of {list(self.choices)}")
        if self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo)):
            raise ValueError(f"{bad} must be {'>' if self.lo_open else '>='} {self.lo}")
        if self.hi is not None and (v > self.hi or (self.hi_open and v == self.hi)):
            raise ValueError(f"{bad} must be {'<' if self.hi_open else '<='} {self.hi}")
        return v


def law_fields(what: str) -> dict[str, Field]:
    """The scenario fields choosing entries of the law table (`jaxdem.contact.laws`):
    `tangential_law`, `rolling_law` (grain-grain), `rolling_wall` and `wall_sliding` (grain-wall),
    for `what`."""
    from .contact.laws import ROLLING, ROLLING_WALL, TANGENTIAL, WALL_SLIDING

    return {"tangential_law": Field("coulomb", "coulomb", "-", "tangential law: an entry of the law table (coulomb: "
                                    "the Coulomb cap on spring + dashpot; coulomb_dashpot_outside: on the spring "
                                    "alone, the dashpot added while sticking, as LIGGGHTS)", choices=tuple(TANGENTIAL)),
            "rolling_law": Field("spring", "spring", "-", f"rolling resistance {what}: an entry of the law table "
                                 f"(spring: Ai et al. 2011 type C; constant: type A; *_lever: fixed lever "
                                 f"rolling_lever [m]; spring_particle_radius: Yade's lever)",
                                 choices=tuple(k for k in ROLLING if k != "none")),
            "rolling_wall": Field("fricd", "fricd", "-", "grain-wall rolling resistance: 'fricd' (Mr = fricd r_p FN, "
                                  "LS-DYNA's surface-coupling FRICD), 'same' as grain-grain or 'own' (coefficient "
                                  "fricr_wall)", choices=tuple(ROLLING_WALL)),
            "wall_sliding": Field("frics", "frics", "-", "grain-wall sliding: 'frics' (Coulomb at frics) or "
                                  "'static_dynamic' (stick up to frics, slide at fricd; with rolling_wall=same: the "
                                  "paper-text reading of its wall)", choices=tuple(WALL_SLIDING))}


def laws_of(sv: dict, **slots) -> dict:
    """The law-table mapping of a run's fields (`law_fields`) plus `slots`, for `make_state(laws=)`."""
    return {"tangential": sv["tangential_law"], "rolling": sv["rolling_law"], "rolling_wall": sv["rolling_wall"],
            "wall_sliding": sv["wall_sliding"], **slots}


def positive(small, full, unit, help) -> Field:
    """A field that must be > 0."""
    return Field(small, full, unit, help, lo=0, lo_open=True)


def nonnegative(small, full, unit, help) -> Field:
    """A field that must be >= 0."""
    return Field(small, full, unit, help, lo=0)


def switch(default: int, help: str) -> Field:
    """A 0/1 option."""
    return Field(default, default, "-", help, choices=(0, 1))


def parse_sets(items) -> dict:
    """`--set NAME=VALUE` items as {NAME: value}: numbers as int or float, other text as str."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise ValueError(f"--set expects NAME=VALUE, got {it!r}")
        k, v = (t.strip() for t in it.split("=", 1))
        if not k:
            raise ValueError(f"--set expects NAME=VALUE, got {it!r}")
        try:
            f = float(v)
            out[k] = int(f) if f.is_integer() and not any(c in v.lower() for c in ".en") else f
        except ValueError:
            out[k] = v
    return out


def resolve_inputs(fields: dict[str, Field], scale: str, overrides: dict, dtype: str):
    """(scenario values, `Params` with dt unresolved, physics overrides) for one run.

    `overrides` mixes scenario fields, `Params` fields (SI units, `jaxdem.params.PARAM_UNITS`) and
    `contact_angle_deg` [deg]; every value is typed and checked here, before any work.
    """
    import jax.numpy as jnp

    if scale not in ("small", "full"):
        raise ValueError(f"Run field 'scale' = {scale!r} must be 'small' or 'full'")
    phys, scen = {}, {}
    for k, v in overrides.items():
        if k in fields:
            scen[k] = v
        elif k in PARAM_UNITS:
            phys[k] = v
        elif k == "contact_angle_deg":
            phys["contact_angle"] = math.radians(_number("contact_angle_deg", v, "deg"))
        else:
            raise ValueError(f"Unknown parameter name {k!r}; scenario fields: {sorted(fields)}; "
                             f"physical parameters: {sorted(PARAM_UNITS)}")
    sv = {k: f.cast(k, scen.get(k, f.default(scale)), scale) for k, f in fields.items()}
    phys = {k: v if isinstance(v, (tuple, list)) else _number(k, v, PARAM_UNITS[k][0]) for k, v in phys.items()
            if k != "contact_angle"} | ({"contact_angle": phys["contact_angle"]} if "contact_angle" in phys else {})
    params = make_params(dtype=jnp.float32 if dtype == "float32" else jnp.float64, **phys)
    return sv, params, phys


def _number(name, value, unit) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"Parameter '{name}' = {value!r} [{unit}] is not a number") from None


def cache_path(prefix: str, key: dict) -> str:
    """File for a prepared specimen in $JAXDEM_CACHE (default ~/.cache/jaxdem), named by a hash of
    `key` (every input the preparation depends on, JSON-serialisable)."""
    import hashlib

    h = hashlib.sha1(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]
    return os.path.join(cache_root(), f"{prefix}-{h}.npz")


def cache_root() -> str:
    """The specimen cache folder: $JAXDEM_CACHE, default ~/.cache/jaxdem."""
    return os.environ.get("JAXDEM_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "jaxdem"))


def cache_entries() -> list[tuple[str, int]]:
    """(path, size [bytes]) of every prepared specimen in the cache (`jaxdem cache`)."""
    root = cache_root()
    if not os.path.isdir(root):
        return []
    return [(os.path.join(root, f), os.path.getsize(os.path.join(root, f))) for f in sorted(os.listdir(root))
            if f.endswith(".npz")]


def cached(prefix: str, key: dict, compute: Callable, enabled: bool = True):
    """A prepared specimen from the cache, or `compute()` stored there.

    `compute()` returns (dict of numpy arrays, JSON-serialisable info); the file is
    `cache_path(prefix, key)`, written atomically. The returned info of a cached specimen has
    `from_cache` = its path."""
    path = cache_path(prefix, key)
    if enabled and os.path.exists(path):
        d = np.load(path)
        info = json.loads(str(d["info"]))
        info["from_cache"] = path
        return {k: d[k] for k in d.files if k != "info"}, info
    arrays, info = compute()
    if enabled:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = path + ".tmp.npz"
        np.savez(tmp, info=json.dumps(info), **arrays)
        os.replace(tmp, path)
    return arrays, info


@functools.lru_cache(maxsize=1)
def source_commit() -> str | None:
    """The git commit of the jaxdem sources that run (with "+changes" when the checkout has
    uncommitted changes to tracked files), or None outside a git checkout: a result names the
    code that made it."""
    import subprocess

    here = os.path.dirname(os.path.abspath(__file__))
    try:
        run = lambda *a: subprocess.run(["git", "-C", here, *a], capture_output=True, text=True, timeout=5)
        head = run("rev-parse", "HEAD")
        if head.returncode != 0:
            return None
        dirty = run("status", "--porcelain", "--untracked-files=no").stdout.strip()
        return head.stdout.strip() + ("+changes" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


#: The files of a run in its output folder: a folder holding one is an earlier run.
RUN_FILES = ("summary.json", "manifest.json", "checkpoint.npz", "trajectory.h5", "table.json")

# Memory of a run: compilation and buffers (fixed) plus the state and neighbour lists per grain,
# measured on the settled column (32,000 grains: 1.09 GB peak float32, 0.82 GB at 8,000) with a
# margin for float64 and the lists' headroom.
_MEMORY_FIXED = 0.8 * 2**30
_MEMORY_PER_GRAIN = (16 * 1024, 32 * 1024)  # float32; mixed or float64 [bytes]


def estimate_memory(n_grains: int, dtype: str, members: int = 1) -> float:
    """Estimated peak memory of a run of `members` x `n_grains` grains [bytes]."""
    return _MEMORY_FIXED + members * n_grains * _MEMORY_PER_GRAIN[dtype != "float32"]


def check_memory(n_grains: int, dtype: str, members: int = 1) -> None:
    """Refuse (`ValueError` naming 'n_particles') a run of `members` x `n_grains` grains whose
    estimated memory (`estimate_memory`) exceeds this machine's."""
    need, have = estimate_memory(n_grains, dtype, members), machine_memory()
    if have and need > have:
        raise ValueError(f"Scenario field 'n_particles': {n_grains:,} grains x {members} member(s) need about "
                         f"{need / 2**30:.3g} GiB ({_MEMORY_FIXED / 2**30:.2g} GiB + "
                         f"{_MEMORY_PER_GRAIN[dtype != 'float32'] / 1024:.0f} kiB per grain, measured on the "
                         f"settled column), more than this machine's {have / 2**30:.3g} GiB")


def machine_memory() -> float:
    """Total memory of this machine [bytes] (0 if unknown)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 0.0


def _check_out(out: str, resume: bool, overwrite: bool) -> None:
    """Refuse an output folder that is a file, lies under a file, is not writable, or holds an
    earlier run (unless resuming or overwriting); `ValueError` naming the path."""
    if resume and overwrite:
        raise ValueError("Run fields 'resume' and 'overwrite' exclude each other")
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"Run field 'out' = {out!r} is a file, not a folder")
    up = os.path.abspath(out)
    while not os.path.exists(up):
        up = os.path.dirname(up)
    if not os.path.isdir(up):
        raise ValueError(f"Run field 'out' = {out!r} lies under the file {up!r}")
    if not os.access(up, os.W_OK | os.X_OK):
        raise ValueError(f"Run field 'out' = {out!r}: {up!r} is not writable")
    if not (resume or overwrite) and os.path.isdir(out):
        found = [f for f in RUN_FILES if os.path.exists(os.path.join(out, f))]
        if found:
            raise ValueError(f"Run field 'out' = {out!r} holds an earlier run ({', '.join(found)}): continue it with "
                             f"--resume (resume=True) or replace it with --overwrite (overwrite=True)")


def _dict_diff(old: dict, new: dict) -> str:
    """The fields in which two dicts differ, with both values ('name': old in the checkpoint, new now)."""
    diff = sorted(k for k in set(old) | set(new) if json.dumps(old.get(k)) != json.dumps(new.get(k)))
    return "; ".join(f"'{k}': {_show(old.get(k))} in the checkpoint, {_show(new.get(k))} now" for k in diff)


def _show(v) -> str:
    """A value for a message: floats to 7 significant digits (float32 parameters print as set)."""
    if isinstance(v, float):
        return f"{v:.7g}"
    if isinstance(v, list):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    return repr(v)


def _json(x):
    return json.loads(json.dumps(x, default=str))


@dataclasses.dataclass
class Phase:
    """One stepping phase of a scenario.

    Attributes:
      name: Shown in progress lines and stored in checkpoints.
      steps: Steps of the phase [-], counted from its start; a function (run, carry) -> int is
        evaluated when the phase starts (or resumes).
      chunk: Steps per jitted call [-] (also the interval of frames and checkpoints).
      start: (run, carry, config) -> (carry, config): the change of set-up that opens the phase
        (a wall set moving, grains removed); not repeated when the phase is resumed.
      stop_when: Predicate on the carry after a chunk that ends the phase early (also checked
        when a phase resumes: a phase that had already stopped takes no step).
      on_chunk: Called with the carry after every chunk (trajectory frames).
      advance: (params) -> `jaxdem.loop.Stepper` of this phase (default: single-state stepping).
    """

    name: str
    steps: int | Callable
    chunk: int | Callable
    start: Callable | None = None
    stop_when: Callable | None = None
    on_chunk: Callable | None = None
    stepper: Callable | None = None


class Run:
    """One run of a scenario: validated inputs, output folder, checkpoint and resume.

    Args:
      name: Scenario name. fields: its `Field` table. out: output folder (None: a preparation
        that writes nothing, e.g. a calibration member).
      scale, seed, dtype: as for `jaxdem run`. progress: progress lines on stderr.
      resume: continue from `out/checkpoint.npz` (the same call; only `may_change` may differ).
      overwrite: replace an earlier run in `out` (without it, and without `resume`, a folder
        holding one of `RUN_FILES` is refused before any work).
      may_change: scenario fields a resumed run may change (stopping rules).
      overrides: scenario and physics values (`resolve_inputs`).
    """

    def __init__(self, name: str, fields: dict[str, Field], out: str, *, scale: str = "small", seed: int = 0,
                 dtype: str = "float32", progress: bool = True, resume: bool = False, overwrite: bool = False,
                 may_change: tuple[str, ...] = (), overrides: dict | None = None):
        self.t0 = time.perf_counter()
        self.name, self.fields, self.out, self.overwrite = name, fields, out, overwrite
        if out is not None:
            _check_out(out, resume, overwrite)
        self.scale, self.seed, self.dtype, self.progress, self.resume = scale, int(seed), dtype, progress, resume
        self.may_change = tuple(may_change)
        self.sv, self.params, _ = resolve_inputs(fields, scale, dict(overrides or {}), dtype)
        self.checkpoint_path = None if out is None else os.path.join(out, "checkpoint.npz")
        self.saved = None
        if resume:
            if out is None:
                raise ValueError("Run field 'resume' = True needs an output folder 'out'")
            if not os.path.exists(self.checkpoint_path):
                raise ValueError(f"Run field 'resume' = True but there is no checkpoint {self.checkpoint_path}")
            self.saved_arrays, self.saved = _checkpoint.load(self.checkpoint_path)
        self.config = None
        self.phase_names: list[str] = []
        self.resumed_at = None

    # ------------------------------------------------------------------ folder, clock, messages
    def prepare_out(self) -> str:
        """Create the output folder (after every refusal: a refused call changes nothing on disk),
        remove an earlier run's files when overwriting, and write `manifest.json` with status
        'running' (a crashed or killed run keeps it; `finish` marks the end)."""
        os.makedirs(self.out, exist_ok=True)
        if self.overwrite and not self.resume:
            for f in RUN_FILES + ("trajectory.xdmf",):
                if os.path.exists(self.path(f)):
                    os.remove(self.path(f))
        self._manifest(status="running", started=time.strftime("%Y-%m-%dT%H:%M:%S%z"), resumed=bool(self.resume),
                       command=sys.argv, pid=os.getpid())
        return self.out

    def _manifest(self, **fields) -> None:
        from .io import write_summary

        old = {}
        if os.path.exists(self.path("manifest.json")):
            with open(self.path("manifest.json")) as f:
                old = json.load(f)
        write_summary(self.path("manifest.json"), {**old, "scenario": self.name, **fields})

    def finish(self, summary: dict, folder: str | None = None) -> dict:
        """Write `summary.json` (atomically, once the run is complete) into `folder` (default
        `out`) and mark the manifest 'finished'. Returns `summary`."""
        from .io import write_summary

        write_summary(os.path.join(folder or self.out, "summary.json"), summary)
        if folder is None or os.path.abspath(folder) == os.path.abspath(self.out):
            self._manifest(status="finished", finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                           wall_time_s=self.elapsed())
        return summary

    def check_memory(self, n_grains: int, members: int = 1) -> None:
        """Refuse a run whose estimated memory exceeds this machine's (`check_memory`)."""
        check_memory(n_grains, self.dtype, members)

    def path(self, name: str) -> str:
        return os.path.join(self.out, name)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def say(self, text: str) -> None:
        if self.progress:
            print(f"[{self.name}] {text}", file=sys.stderr)

    def write_table(self, rows: list[dict], **extra) -> None:
        """`table.csv` (one line per row) and `table.json` ({"rows": rows, **extra}) in `out`."""
        import csv

        from .io import write_summary

        tmp = self.path("table.csv.tmp")
        with open(tmp, "w", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=list(rows[0]))
            wr.writeheader()
            wr.writerows(rows)
        os.replace(tmp, self.path("table.csv"))
        write_summary(self.path("table.json"), {"rows": rows, **extra})

    def header(self) -> dict:
        """The fields every summary starts with (`source_commit`: `source_commit()`)."""
        from . import __version__

        return {"scenario": self.name, "scale": self.scale, "seed": self.seed, "jaxdem_version": __version__,
                "source_commit": source_commit(), "dtype": self.dtype}

    # ------------------------------------------------------------------ resume
    def identity(self, params=None, **extra) -> dict:
        """What a checkpoint must share with the call that resumes it (JSON-normalised): scale,
        seed, dtype, `params` (a `Params`, or a list of them for a batch; default the run's),
        the scenario fields but `may_change`, and `extra`."""
        params = self.params if params is None else params
        p = [q.to_dict() for q in params] if isinstance(params, (list, tuple)) else params.to_dict()
        return _json({"scale": self.scale, "seed": self.seed, "dtype": self.dtype, "params": p,
                      "scenario": {k: v for k, v in self.sv.items() if k not in self.may_change}, **extra})

    def check_resume(self, expected: dict, derived: tuple[str, ...] = ()) -> None:
        """Refuse a checkpoint whose identity differs from `expected` (`ValueError` naming the
        field and both values). A scenario field or `Params` field the checkpoint lacks was added
        later: the run had that field's default, which is what the comparison assumes.

        `derived`: names (top-level or `Params` fields) left out of the comparison, for a first
        check before the work that decides them (e.g. VOL from a prepared specimen)."""
        if derived:
            drop = lambda d: {k: v for k, v in d.items() if k not in derived} if isinstance(d, dict) else d
            strip = lambda ident: {k: ([drop(q) for q in v] if k == "params" and isinstance(v, list) else
                                       drop(v) if k == "params" else v) for k, v in ident.items() if k not in derived}
            expected, saved_all = strip(expected), strip(self.saved)
        else:
            saved_all = self.saved
        saved = {k: saved_all.get(k) for k in expected}
        if isinstance(saved.get("scenario"), dict):
            scen = {k: self.fields[k].default(self.scale) for k in expected.get("scenario", {})
                    if k in self.fields and k not in saved["scenario"]}
            saved["scenario"] = {**scen, **saved["scenario"]}
        import jax.numpy as jnp

        default = make_params(dtype=jnp.float32 if self.dtype == "float32" else jnp.float64).to_dict()
        fill = lambda old, new: {**_json({k: default.get(k) for k in new if k not in old}), **old}
        if isinstance(saved.get("params"), dict) and isinstance(expected.get("params"), dict):
            saved["params"] = fill(saved["params"], expected["params"])
        elif isinstance(saved.get("params"), list) and isinstance(expected.get("params"), list):
            saved["params"] = [fill(o, n) if isinstance(o, dict) else o
                               for o, n in zip(saved["params"], expected["params"])] + saved["params"][len(expected["params"]):]
        for k, v in expected.items():
            old = saved.get(k)
            if json.dumps(old, sort_keys=True) == json.dumps(v, sort_keys=True):
                continue
            if isinstance(v, list) and isinstance(old, list) and len(v) == len(old) and all(
                    isinstance(a, dict) and isinstance(b, dict) for a, b in zip(v, old)):
                shown = "; ".join(f"member {q}: {_dict_diff(o, n)}" for q, (o, n) in enumerate(zip(old, v))
                                  if json.dumps(o, sort_keys=True) != json.dumps(n, sort_keys=True))
                raise ValueError(f"Run field 'resume': the checkpoint {self.checkpoint_path} has another '{k}' "
                                 f"({shown}); only {' and '.join(self.may_change) or 'nothing'} may change")
            if isinstance(v, dict) and isinstance(old, dict):
                raise ValueError(f"Run field 'resume': the checkpoint {self.checkpoint_path} has another '{k}' "
                                 f"({_dict_diff(old, v)}); only {' and '.join(self.may_change) or 'nothing'} may change")
            raise ValueError(f"Run field 'resume': the checkpoint {self.checkpoint_path} has '{k}' = {old!r}, this "
                             f"call {v!r}; only {' and '.join(self.may_change) or 'nothing'} may change")

    def save(self, members: list, meta: dict) -> None:
        """Write the checkpoint (the complete state of every member) atomically (none without `out`)."""
        if self.checkpoint_path is None:
            return
        _checkpoint.save(self.checkpoint_path, members, meta)

    def restore(self, make: Callable, batch: bool = False):
        """The saved members, each rebuilt by `make(phase, position, radius)` -> (template state,
        config) and filled from the checkpoint. Returns (state, config); with `batch`, the
        members are brought to one neighbour spec and stacked (a leading member axis)."""
        from .batch import harmonise, shard, stack

        out, config = [], None
        for a in self.saved_arrays:
            template, cfg = make(self.saved.get("phase"), a["position"], a["radius"])
            st, config = _checkpoint.restore_state(template, a, config or cfg)
            out.append(st)
        if not batch:
            return out[0], config
        out, config = harmonise(out, config, 1.0, 1.0)
        return shard(stack(out), len(out)), config

    # ------------------------------------------------------------------ phases
    def phases(self, state, config, params, phases: list[Phase], *, meta: dict, make: Callable | None = None,
               batch: bool = False):
        """Step `state` through `phases`, checkpointing after every chunk.

        `meta`: what a resume needs (the run's `identity`, set-up); the checkpoint adds the
        phase name and where it started. With `resume` (the identity already checked by the
        scenario, `check_resume`), the run continues in the saved phase; `make(phase, position,
        radius)` rebuilds a template of the saved state (`restore`). `batch`: `state` and
        `params` carry a leading member axis (all members share `config`). While a phase runs,
        `phase_start_step` [-] and `phase_start_time` [s] say where it began and `config` is its
        config (`resumed_at` [s]: the time of the resumed state). Returns (state, config,
        {phase name: run info}).
        """
        from .batch import grow_batched, member
        from .loop import Stepper, run_chunks
        from .simulate import advance, advance_batched, grow_capacity

        names = [p.name for p in phases]
        self.phase_names = names
        first, phase_start = 0, None
        self.resumed_at = None
        if self.resume:
            if self.saved.get("phase") not in names:
                raise ValueError(f"Checkpoint {self.checkpoint_path} is in phase {self.saved.get('phase')!r}, not "
                                 f"one of this scenario's phases {names}")
            first = names.index(self.saved["phase"])
            state, config = self.restore(make, batch)
            self.config = config
            phase_start = int(self.saved["phase_start_step"])
            self.phase_start_time = float(self.saved["phase_start_time"])
            self.resumed_at = float(np.max(np.asarray(state.time)))
            self.say(f"resumed from {self.checkpoint_path}: phase {names[first]}, step "
                     f"{int(np.max(np.asarray(state.step)))}, t = {self.resumed_at:.4g} s")
        step_of = lambda s: int(np.max(np.asarray(s.step)))
        members = lambda s: [member(s, k) for k in range(s.position.shape[0])] if batch else [s]
        infos = {}
        for ph in phases[first:]:
            resumed = phase_start is not None
            if not resumed:
                self.config = config
                if ph.start is not None:
                    state, config = ph.start(self, state, config)
                self.config = config
                phase_start = step_of(state)
                self.phase_start_time = float(np.max(np.asarray(state.time)))
            self.phase_start_step = phase_start
            total = ph.steps(self, state) if callable(ph.steps) else int(ph.steps)
            n = max(0, total - (step_of(state) - phase_start))
            if resumed and ph.stop_when is not None and step_of(state) > phase_start and ph.stop_when(state):
                n = 0
            chunk = ph.chunk(self, state) if callable(ph.chunk) else int(ph.chunk)
            if ph.stepper is not None:
                stepper = ph.stepper(params)
            elif batch:
                stepper = Stepper(advance=lambda s, c, kk: advance_batched(s, params, c, kk), grow=grow_batched,
                                  n_particles=int(np.prod(state.position.shape[:2])))
            else:
                stepper = Stepper(advance=lambda s, c, kk: advance(s, params, c, kk), grow=grow_capacity,
                                  n_particles=state.n)
            ckpt_meta = {**meta, "phase": ph.name, "phase_start_step": phase_start,
                         "phase_start_time": self.phase_start_time}

            def on_chunk(s, ph=ph, ckpt_meta=ckpt_meta):
                if ph.on_chunk is not None:
                    ph.on_chunk(s)
                self.save(members(s), ckpt_meta)

            config.check_params(_first(params, batch))  # a Params field no law of the table reads is refused
            if not resumed:
                self.save(members(state), ckpt_meta)
            state, config, infos[ph.name] = run_chunks(state, config, n, chunk, stepper, on_chunk=on_chunk,
                                                       progress=self.progress, label=f"{self.name}: {ph.name}",
                                                       stop_when=ph.stop_when)
            phase_start = None
        return state, config, infos


class Trajectories:
    """The trajectory files of a run (`jaxdem.io.TrajectoryWriter`), one per member, each opened
    at its first frame: a new file, or, when the run resumed in phase `phase` or a later one, the
    existing file continued after the checkpoint's time.

    Args:
      run: The `Run`. paths: one .h5 path per member. params: `Params` (one, or one per member).
      attrs: extra file attributes (one dict, or one per member). kinetic_energy: optional
        state -> kinetic energy [J] per frame. phase: the phase whose start writes the first frame.
    """

    def __init__(self, run: "Run", paths: list[str], params, attrs, kinetic_energy=None, phase: str | None = None):
        self.run, self.paths, self.ke, self.phase = run, list(paths), kinetic_energy, phase
        n = len(self.paths)
        self.params = list(params) if isinstance(params, (list, tuple)) else [params] * n
        self.attrs = list(attrs) if isinstance(attrs, (list, tuple)) else [attrs] * n
        self.writers = []

    def _continue(self) -> bool:
        r = self.run
        if r.resumed_at is None or self.phase is None or not r.saved:
            return False
        names = r.phase_names
        return names.index(r.saved["phase"]) >= names.index(self.phase)

    def append(self, state, batch: bool = False) -> None:
        """One frame of every member (`batch`: `state` has a leading member axis)."""
        from .io import TrajectoryWriter

        if not self.writers:
            after = self.run.resumed_at if self._continue() else None
            for path, p, a in zip(self.paths, self.params, self.attrs):
                os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
                self.writers.append(TrajectoryWriter(path, self.run.config, p, self.ke, extra_attrs=a,
                                                     append_after=after))
        for k, w in enumerate(self.writers):
            w.append(_member(state, k) if batch else state)

    def close(self) -> None:
        for w in self.writers:
            w.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _first(params, batch: bool):
    return _member(params, 0) if batch else params


def _member(batch, k):
    import jax

    return jax.tree_util.tree_map(lambda a: a[k], batch)


def figure(*args, **kwargs):
    """A matplotlib (figure, axes) drawn off screen: a `matplotlib.figure.Figure` that pyplot does
    not know, so neither the global backend nor a notebook's inline figures are touched. Arguments
    as `pyplot.subplots` (figsize, dpi and the grid)."""
    from matplotlib.figure import Figure

    fig = Figure(**{k: kwargs.pop(k) for k in ("figsize", "dpi") if k in kwargs})
    return fig, fig.subplots(*args, **kwargs)


def side_view_png(path: str, position, radius, active=None, title: str = "", xlim=None, zlim=None) -> None:
    """Side view (x-z projection) of the grains, drawn to scale, as PNG; colour = depth y [mm]."""
    from matplotlib.collections import EllipseCollection

    x = np.asarray(position) * 1e3
    r = np.asarray(radius) * 1e3
    if active is not None:
        keep = np.asarray(active, bool)
        x, r = x[keep], r[keep]
    fig, ax = figure(figsize=(7, 4), dpi=120)
    order = np.argsort(x[:, 1])
    ec = EllipseCollection(2 * r[order], 2 * r[order], 0.0, units="xy", offsets=x[order][:, [0, 2]],
                           offset_transform=ax.transData, array=x[order, 1], cmap="viridis", linewidths=0)
    ax.add_collection(ec)
    ax.set_aspect("equal")
    ax.set_xlim(xlim if xlim else (x[:, 0].min() - 1, x[:, 0].max() + 1))
    ax.set_ylim(zlim if zlim else (0, x[:, 2].max() + 1))
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]")
    ax.set_title(title)
    fig.colorbar(ec, ax=ax, label="y [mm] (depth)")
    fig.tight_layout()
    fig.savefig(path)


def top_view_png(path, position, radius, active, extent: float, title: str = "") -> None:
    """Top view of the grains in an `extent` x `extent` [m] square around the axis, as PNG."""
    from matplotlib.collections import EllipseCollection

    x, r = np.asarray(position) * 1e3, np.asarray(radius) * 1e3
    act = np.asarray(active, bool)
    fig, ax = figure(figsize=(5, 5), dpi=120)
    order = np.argsort(x[act, 2])
    ec = EllipseCollection(2 * r[act][order], 2 * r[act][order], 0.0, units="xy", offsets=x[act][order][:, :2],
                           offset_transform=ax.transData, facecolors="saddlebrown", linewidths=0)
    ax.add_collection(ec)
    h = extent * 1e3 / 2
    ax.set_xlim(-h, h); ax.set_ylim(-h, h); ax.set_aspect("equal")
    ax.set_facecolor("#c8ccd0")
    ax.set_xlabel("x [mm]"); ax.set_ylabel("y [mm]"); ax.set_title(title)
    fig.tight_layout(); fig.savefig(path)
