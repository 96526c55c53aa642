"""The experiment runner: field parsing and validation, resume identity checks, the chunk loop's
progress lines, and carrying contact history into a new state by key."""

import io
import os

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import experiment as ex
from jaxdem.scenarios import drop, slump


def test_fields_cast_and_refuse_with_the_field_name_value_and_unit():
    f = ex.nonnegative(0, 0, "-", "grains")
    assert f.cast("n_particles", "12", "small") == 12 and f.cast("n_particles", 12.0, "small") == 12
    with pytest.raises(ValueError, match=r"'n_particles' = 1.5 \[-\] is not an integer"):
        f.cast("n_particles", 1.5, "small")
    with pytest.raises(ValueError, match=r"'output_interval' = -0.002 \[s\] must be > 0"):
        slump.FIELDS["output_interval"].cast("output_interval", -0.002, "small")
    with pytest.raises(ValueError, match=r"'saturation' = 1.0 \[-\] must be < 1"):
        drop.FIELDS["saturation"].cast("saturation", 1.0, "small")
    with pytest.raises(ValueError, match="must be one of"):
        drop.FIELDS["capillary_walls"].cast("capillary_walls", 2, "small")
    with pytest.raises(ValueError, match="must be finite"):
        slump.FIELDS["lift_speed"].cast("lift_speed", float("inf"), "small")


def test_parse_sets_and_resolve_inputs():
    assert ex.parse_sets(["a=1", "b=1.0", "c=2e-3", "d=abc", " e = 3 "]) == {"a": 1, "b": 1.0, "c": 2e-3, "d": "abc",
                                                                         "e": 3}
    with pytest.raises(ValueError, match="NAME=VALUE"):
        ex.parse_sets(["novalue"])
    sv, params, phys = ex.resolve_inputs(slump.FIELDS, "full", {"fricr": 0.3, "n_particles": 100,
                                                                "contact_angle_deg": 30}, "float32")
    assert sv["n_particles"] == 100 and sv["tube_diameter"] == 14e-3
    assert float(params.fricr) == pytest.approx(0.3) and float(params.contact_angle) == pytest.approx(np.radians(30))
    with pytest.raises(ValueError, match="Unknown parameter name 'fricx'"):
        ex.resolve_inputs(slump.FIELDS, "small", {"fricx": 1}, "float32")
    with pytest.raises(ValueError, match=r"Parameter 'fric' = 'abc' \[-\] is not a number"):
        ex.resolve_inputs(slump.FIELDS, "small", {"fric": "abc"}, "float32")
    with pytest.raises(ValueError, match="scale"):
        ex.resolve_inputs(slump.FIELDS, "medium", {}, "float32")


def _run_with_checkpoint(tmp_path, saved: dict, **kw):
    from jaxdem import checkpoint

    (tmp_path / "r").mkdir(exist_ok=True)
    checkpoint.save(str(tmp_path / "r" / "checkpoint.npz"), [], saved)
    return ex.Run("drop", drop.FIELDS, str(tmp_path / "r"), resume=True, may_change=drop.MAY_CHANGE_ON_RESUME,
                  overrides=kw)


def test_resume_refusal_names_the_field_and_both_values(tmp_path):
    run = ex.Run("drop", drop.FIELDS, None, may_change=drop.MAY_CHANGE_ON_RESUME)
    ident = run.identity(cases=[[0.1, 40.0, 25.0]])
    res = _run_with_checkpoint(tmp_path, ident, NDAMP=0.5)
    with pytest.raises(ValueError, match=r"'NDAMP': 0.7.* in the checkpoint, 0.5 now"):
        res.check_resume(res.identity(cases=[[0.1, 40.0, 25.0]]))
    res = _run_with_checkpoint(tmp_path, ident, max_time=1.0)  # a stopping rule may change
    res.check_resume(res.identity(cases=[[0.1, 40.0, 25.0]]))
    with pytest.raises(ValueError, match="'cases'"):
        res.check_resume(res.identity(cases=[[0.2, 40.0, 25.0]]))
    res = ex.Run("drop", drop.FIELDS, str(tmp_path / "r"), seed=3, resume=True, may_change=drop.MAY_CHANGE_ON_RESUME)
    with pytest.raises(ValueError, match="'seed' = 0, this call 3"):
        res.check_resume(res.identity(cases=[[0.1, 40.0, 25.0]]))


def test_resume_reads_fields_the_checkpoint_lacks_as_their_defaults(tmp_path):
    """A checkpoint written before a scenario field or a Params field existed resumes when the
    call leaves it at its default, and is refused, naming it, when the call changes it."""
    run = ex.Run("drop", drop.FIELDS, None, may_change=drop.MAY_CHANGE_ON_RESUME)
    old = run.identity()
    del old["scenario"]["rolling_law"]
    del old["params"]["rolling_lever"]
    _run_with_checkpoint(tmp_path, old).check_resume(run.identity())
    res = _run_with_checkpoint(tmp_path, old, rolling_law="constant")
    with pytest.raises(ValueError, match="rolling_law"):
        res.check_resume(res.identity())
    res = _run_with_checkpoint(tmp_path, old, rolling_lever=1e-4)
    with pytest.raises(ValueError, match="rolling_lever"):
        res.check_resume(res.identity())
    with pytest.raises(ValueError, match="no checkpoint"):
        ex.Run("drop", drop.FIELDS, str(tmp_path / "none"), resume=True)


def test_progress_is_one_line_per_update_in_a_file():
    from jaxdem.loop import Progress

    buf = io.StringIO()
    p = Progress(10, 100, True, "x", stream=buf)
    for k in (0, 5, 10):
        p(k, 1e-3 * k)
    lines = buf.getvalue().splitlines()
    assert len(lines) == 3 and "\r" not in buf.getvalue() and lines[-1].startswith("[x] step 10/10")


def test_progress_reports_rebuilds_per_chunk_and_the_run_counts_them(capsys):
    """Each progress line names the chunk's neighbour-list rebuilds (why a run slows down); the
    info's total is their sum, across the regrowths of a compacting column."""
    from jaxdem import simulate
    from jaxdem.scenarios import column

    state, config, p, _ = column.build("small", n_particles=120, drop_velocity=1.0)
    s, _, info = simulate.run(state, p, config, 6000, chunk=2000, progress=True, label="col")
    lines = [l for l in capsys.readouterr().err.splitlines() if l.startswith("[col] step") and "/6000" in l][1:]
    per_chunk = [int(l.split(" rebuilds")[0].rsplit(" ", 1)[1]) for l in lines]
    assert len(per_chunk) == 3 and sum(per_chunk) == info["neighbour_rebuilds"] > 0
    # A regrowth re-allocates the list (its own count restarts); the last chunk ran on the last list.
    assert per_chunk[-1] <= int(s.pairs.rebuilds)


def test_carry_history_by_key_through_a_padding():
    from jaxdem.state import make_state
    from jaxdem.transfer import carry_history, pad_index

    g = np.arange(4) * 0.39e-3
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + 0.3e-3
    r = np.full(len(x), 0.2e-3)
    kw = dict(box_lo=(-1e-3,) * 3, box_hi=(3e-3,) * 3)
    state, _ = make_state(x, r, **kw)
    i, j = np.asarray(state.pairs.i), np.asarray(state.pairs.j)
    n = state.n
    tag = np.where(i < n, i * 1000.0 + j, 0.0).astype(np.float32)
    state = state.replace(pair_history={**state.pair_history, "sliding": jnp.asarray(tag)})
    xp = np.concatenate([x, [[2.5e-3, 2.5e-3, 2.5e-3], [2.5e-3, -0.5e-3, 2.5e-3]]])
    new, _ = make_state(xp, np.concatenate([r, [0.2e-3, 0.2e-3]]), **kw)
    new = carry_history(state, new, pad_index(n, n + 2))
    ni, nj = np.asarray(new.pairs.i), np.asarray(new.pairs.j)
    got = np.asarray(new.pair_history["sliding"])
    real = ni < n
    assert real.sum() > 20
    np.testing.assert_array_equal(got[real], (ni * 1000.0 + nj)[real])
    with pytest.raises(ValueError, match="n_pad"):
        pad_index(5, 4)


def test_summaries_name_the_source_commit():
    """A summary's header names the git commit of the code that ran (this checkout's HEAD)."""
    import re
    import subprocess

    head = subprocess.run(["git", "-C", os.path.dirname(ex.__file__), "rev-parse", "HEAD"], capture_output=True,
                          text=True)
    got = ex.source_commit()
    if head.returncode != 0:  # an installed copy outside a checkout
        assert got is None
        return
    assert re.fullmatch(r"[0-9a-f]{40}(\+changes)?", got) and got.startswith(head.stdout.strip())
    assert ex.Run("slump", {}, None).header()["source_commit"] == got
