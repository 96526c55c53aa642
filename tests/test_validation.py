"""Bad input fails eagerly, before jit, with a ValueError naming the field; no recompilation."""


import jax
import jax.numpy as jnp
import pytest

from jaxdem import simulate
from jaxdem.params import make_params
from jaxdem.state import make_state
from jaxdem.walls import make_walls

BOX = dict(box_lo=(-1e-2,) * 3, box_hi=(1e-2,) * 3)


def test_negative_radius():
    with pytest.raises(ValueError, match="radius"):
        make_state([[0, 0, 0]], [-1e-4], **BOX)


def test_nan_position():
    with pytest.raises(ValueError, match="position"):
        make_state([[0, float("nan"), 0]], [1e-4], **BOX)


def test_poisson_ratio_half_or_more():
    with pytest.raises(ValueError, match="poisson_ratio"):
        make_params(poisson_ratio=0.5)


@pytest.mark.parametrize("v", [-0.1, 1.2])
def test_ndamp_outside_unit_interval(v):
    with pytest.raises(ValueError, match="NDAMP"):
        make_params(NDAMP=v)


def test_unknown_parameter_names():
    with pytest.raises(ValueError, match="fricx"):
        make_params(fricx=0.1)
    with pytest.raises(ValueError, match="Unknown parameter"):
        make_params().replace(frcr=0.1)


def test_time_step_above_stability_limit_refused():
    state, config = make_state([[0, 0, 0]], [1e-4], **BOX)
    p = make_params(dt=1e-5)
    with pytest.raises(ValueError, match="'dt'"):
        simulate.resolve_params(p, state.radius)
    # run() validates a user time step before anything is compiled.
    with pytest.raises(ValueError, match="'dt'"):
        simulate.run(state, p, config, 10, progress=False)


def test_lsdyna_default_tssfac_is_unstable_with_ndamp_07():
    # docs/physics.md §5: TSSFAC = 0.9 in eq. (5) exceeds the damped limit 0.736 sqrt(m*/Kn).
    state, _ = make_state([[0, 0, 0]], [1e-4], **BOX)
    with pytest.raises(ValueError, match="stability"):
        simulate.resolve_params(make_params(TSSFAC=0.9), state.radius)
    p = simulate.resolve_params(make_params(), state.radius)
    assert float(p.dt) < simulate.critical_time_step(state.radius, p)


def test_particle_overlapping_wall_at_start():
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))])
    with pytest.raises(ValueError, match="overlaps wall"):
        make_state([[0, 0, 0.5e-4]], [1e-4], walls=walls, **BOX)
    make_state([[0, 0, 0.999e-4]], [1e-4], walls=walls, **BOX)  # within tolerance


def test_bad_wall_and_domain_fields():
    with pytest.raises(ValueError, match="radius"):
        make_walls(cylinders=[dict(base=(0, 0, 0), radius=-1.0, length=1.0)])
    with pytest.raises(ValueError, match="box_lo"):
        make_state([[0, 0, 0]], [1e-4], box_lo=(1, 1, 1), box_hi=(0, 0, 0))
    with pytest.raises(ValueError, match="outside the domain"):
        make_state([[0.5, 0, 0]], [1e-4], **BOX)


def test_parameter_change_does_not_recompile():
    state, config = make_state([[0, 0, 1e-3], [0, 0, 1.3e-3]], [1e-4, 1e-4], **BOX)
    p = simulate.resolve_params(make_params(), state.radius)
    simulate.rollout(state, p, config, 5)
    n0 = simulate.rollout._cache_size()
    for v in (0.05, 0.2, 0.3):
        out = simulate.rollout(state, p.replace(fricr=v, fricd=v, NDAMP=0.5, dt=float(p.dt) * 0.9), config, 5)
        jax.block_until_ready(out.position)
    assert simulate.rollout._cache_size() == n0
    simulate.advance(state, p, config, jnp.int32(3))
    m0 = simulate.advance._cache_size()
    simulate.advance(state, p.replace(fric=0.1), config, jnp.int32(7))
    assert simulate.advance._cache_size() == m0
