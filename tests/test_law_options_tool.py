"""results/law_options.py: the commands it runs and the statistics it collects."""

import importlib.util
import math
import os

import pytest

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_spec = importlib.util.spec_from_file_location("law_options", os.path.join(HERE, "results", "law_options.py"))
law_options = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(law_options)


def _summary(h, a):
    return {"pile_height_mm": h, "angle_of_repose_deg": a, "base_angle_deg": a - 1, "profile_exponent": 1.0,
            "footprint_radius_mm": 20.0, "at_rest": True}


def test_collect_gives_means_pooled_noise_and_differences():
    out = law_options.collect({"default": {0: _summary(3.0, 8.0), 1: _summary(3.2, 10.0)},
                               "both_outside": {0: _summary(4.0, 12.0), 1: _summary(4.4, 12.0)},
                               "particle_radius": {0: _summary(3.1, 9.0)}})
    assert out["per_option"]["default"]["pile_height_mm"]["mean"] == pytest.approx(3.1)
    # Pooled over the two options with two seeds: var = (0.02 + 0.08) / 2.
    sd = math.sqrt((0.02 + 0.08) / 2)
    assert out["pooled_seed_sd"]["pile_height_mm"]["sd"] == pytest.approx(sd)
    d = out["difference_from_default"]["both_outside"]["pile_height_mm"]
    assert d["difference"] == pytest.approx(1.1) and d["standard_error"] == pytest.approx(sd)
    one = out["difference_from_default"]["particle_radius"]["pile_height_mm"]
    assert one["standard_error"] == pytest.approx(math.sqrt(sd**2 / 1 + sd**2 / 2))
    assert out["runs"]["particle_radius"]["0"]["at_rest"] is True


def test_each_option_is_one_run_command_of_the_public_cli():
    from jaxdem.cli import build_parser

    for name in law_options.OPTIONS:
        args = build_parser().parse_args(law_options.command(name, 1, "runs/x"))
        sets = dict(s.split("=") for s in args.set)
        assert sets["rolling_wall"] == "same" and sets["wall_sliding"] == "static_dynamic"
        for k, v in law_options.OPTIONS[name].items():
            assert sets[k] == v
